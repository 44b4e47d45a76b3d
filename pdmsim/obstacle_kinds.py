"""What a scenario's obstacles are, for the code that must know: which kinds a planner
handles, and how far a disc is from every obstacle at a given time.

``s`` below is a ``pdmsim.scenario.Scenario`` (this module does not import it: the
scenario's validation uses these functions).
"""
from __future__ import annotations

import numpy as np

from .errors import InputError
from .geometry import box_signed_distance


def require_obstacle_kinds(s, who: str, *, boxes: bool = False, movers: bool = False) -> None:
    """Refuse (``InputError``: exit 2, one line) a scenario with boxes or moving cylinders
    when ``who`` (a planner's name) does not handle them (``boxes``, ``movers`` False):
    a planner must not silently plan as if they were not there."""
    if s.n_boxes and not boxes:
        raise InputError(f"{who}: box obstacles are not supported yet (obstacle {int(s.box_ids[0])} is a box)")
    if s.n_movers and not movers:
        raise InputError(f"{who}: moving obstacles are not supported yet (obstacle {int(s.mover_ids[0])} moves)")


def endpoint_gaps(s, pts: np.ndarray, t: float) -> tuple[np.ndarray, np.ndarray]:
    """((N, M_all) surface gaps [m] from discs of the agents' radii at pts (N, 2) to every
    obstacle at time t [s] (negative: overlap), (M_all,) their file indices), columns in
    ``obstacle_ids`` order."""
    r = s.radii[:, None]
    cols = [np.linalg.norm(pts[:, None] - s.obstacle_centers, axis=-1) - s.obstacle_radii - r]
    if s.n_boxes:
        cols.append(box_signed_distance(pts, s.boxes) - r)
    if s.n_movers:
        c = s.mover_centers([t])[0]
        cols.append(np.linalg.norm(pts[:, None] - c, axis=-1) - s.mover_radii - r)
    return np.concatenate(cols, axis=1), s.obstacle_ids
