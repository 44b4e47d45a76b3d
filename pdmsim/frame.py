"""The unit frame: the workspace mapped into [-1, 1]^2, shared by the diffusion model and the projection.

x_unit = (x - center) / scale with ``center`` the workspace centre and ``scale`` half the larger
workspace side [m], so every workspace shape maps into the same box and one model serves any
workspace size (the shipped checkpoint was trained in this frame: keep it exactly). The
projection (``planners.projection.problem``) solves in the same coordinates. Lengths (radii, step limits vmax*dt, noise levels) divide by ``scale``.
Works on numpy arrays and torch tensors alike (points have shape (..., 2)).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pdmsim.scenario import Scenario


@dataclass(frozen=True)
class Frame:
    center: np.ndarray  # (2,) [m]
    scale: float  # [m] per unit

    def _c(self, x):
        if isinstance(x, np.ndarray):
            return self.center
        import torch

        return torch.as_tensor(self.center, dtype=x.dtype, device=x.device)

    def to_unit(self, x):
        """Points (..., 2) [m] -> unit coordinates."""
        return (x - self._c(x)) / self.scale

    def to_metres(self, x):
        """Points (..., 2) in unit coordinates -> [m]."""
        return x * self.scale + self._c(x)

    def length_to_unit(self, r):
        return r / self.scale

    def length_to_metres(self, r):
        return r * self.scale


def frame_of_workspace(workspace) -> Frame:
    """The frame of a workspace ``[[xmin, ymin], [xmax, ymax]]`` [m]."""
    ws = np.asarray(workspace, float)
    return Frame(center=ws.mean(axis=0), scale=float(0.5 * np.max(ws[1] - ws[0])))


def frame_of(scn: Scenario) -> Frame:
    """The frame of ``scn``'s workspace."""
    return frame_of_workspace(scn.workspace)
