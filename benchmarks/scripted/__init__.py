"""Scripted policies on the env: the demo's episodes and frames (``demo``), the reward sweep (``reward_sweep``)."""
