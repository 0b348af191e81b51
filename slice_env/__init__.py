"""slice_env: a MuJoCo benchmark environment for robotic vegetable slicing.

``import slice_env`` registers three Gymnasium environments:

* ``SliceVegetable-v0``: cucumber or tomato, drawn per episode;
* ``SliceCucumber-v0`` and ``SliceTomato-v0``: one vegetable only.

Each has a time limit of 24 cuts. ``gymnasium.make("slice_env:SliceVegetable-v0")`` imports this
module first, so it works without the explicit import. ``LogThicknessAction``
(``slice_env.wrappers``) gives learning code the thickness on a log scale in ``[-1, 1]``.
"""

from slice_env.rendering import select_gl_backend

# Before anything imports mujoco: MuJoCo reads MUJOCO_GL once, at import.
select_gl_backend()

from gymnasium.envs.registration import register, registry  # noqa: E402

from slice_env.env import ENV_VERSION, SliceVegetableEnv  # noqa: E402
from slice_env.scene import NUM_SLICE_POOL  # noqa: E402
from slice_env.task import ExecutionErrorConfig  # noqa: E402
from slice_env.wrappers import LogThicknessAction  # noqa: E402

# ENV_VERSION is the env's version (datasets and results record it); the package's own version is
# its distribution metadata (``importlib.metadata.version("slice-bench")``).
__all__ = ["ENV_VERSION", "ExecutionErrorConfig", "LogThicknessAction", "SliceVegetableEnv"]

_ENVS = {"SliceVegetable-v0": "mixed", "SliceCucumber-v0": "cucumber", "SliceTomato-v0": "tomato"}
for _env_id, _vegetable in _ENVS.items():
    if _env_id not in registry:
        register(
            id=_env_id,
            entry_point="slice_env.env:SliceVegetableEnv",
            max_episode_steps=NUM_SLICE_POOL,
            kwargs={"vegetable": _vegetable},
        )
