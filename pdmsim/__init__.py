"""pdmsim: plan collision-free trajectories for teams of disc robots and prove them in MuJoCo."""
# The GL backend must be chosen before anything imports mujoco.
from . import gl  # noqa: F401

__version__ = "0.1.0"
