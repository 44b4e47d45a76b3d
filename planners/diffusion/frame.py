"""The network's unit coordinates: ``pdmsim.frame`` (one frame for the model and the projection)."""
from pdmsim.frame import Frame, frame_of, frame_of_workspace

__all__ = ["Frame", "frame_of", "frame_of_workspace"]
