"""Learning agents and data for slice-bench: the slicing dataset (``agents.data``) and the models trained on it."""
