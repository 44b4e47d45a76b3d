"""Planners: the registry of methods, the projection, the repair, classical and diffusion planners."""
# pdmsim first: it pins the BLAS thread count before numpy is imported (``pdmsim.threads``).
import pdmsim  # noqa: F401
