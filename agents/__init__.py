"""Learning agents and data for slice-bench: the slicing dataset (``agents.data``) and the models trained on it."""

# Before torchrl or anything else can import mujoco: slice_env picks the headless GL backend, which
# MuJoCo reads once, at its import.
import slice_env  # noqa: E402, F401
