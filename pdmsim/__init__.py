"""pdmsim: plan collision-free trajectories for teams of disc robots and prove them in MuJoCo."""
# One BLAS thread (``threads``) and the GL backend must be chosen before numpy and mujoco load.
from . import threads  # noqa: F401  (first: before anything imports numpy)
from . import gl  # noqa: F401

__version__ = "0.1.0"
