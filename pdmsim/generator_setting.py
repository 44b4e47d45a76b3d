"""The generated robots' setting and the margin the planners keep for them.

One source for ``pdmsim.generators`` and ``pdmsim.world_families`` (which the generators'
family table imports, so it cannot import them): unit square, H = ``HORIZON`` waypoints
``DT`` [s] apart, radius ``RADIUS`` [m], top speed ``VMAX`` [m/s], amax = ``AMAX_PER_VMAX``
x vmax [m/s^2], ``MARGIN`` [m] of free space around every start and goal, and the speed
budget's slack over the straight line (``SLACK_STRAIGHT``) and the shortest free path
(``SLACK_PATH``).
"""
from __future__ import annotations

import numpy as np

from controllers.tracker import tracking_error_bound

HORIZON = 64
DT = 0.1  # s
RADIUS = 0.025  # m
VMAX = 0.5  # m/s
AMAX_PER_VMAX = 4.0  # 1/s: amax = 4 vmax, full speed from rest in a quarter of a second (2 m/s^2 at 0.5 m/s)
MARGIN = 0.01  # m: free space kept around every start/goal (discs, obstacles, walls)
SLACK_STRAIGHT = 1.5  # budget >= this x straight-line distance
SLACK_PATH = 1.3  # budget >= this x shortest free path


def tracking_margin(vmax):
    """The planners' full margin [m] (shaped like ``vmax``) of a generated robot of top speed
    ``vmax`` [m/s]: its tracker's error bound (``controllers.tracker.tracking_error_bound``)
    at ``DT`` with amax = ``AMAX_PER_VMAX`` x vmax."""
    vmax = np.asarray(vmax, float)
    return tracking_error_bound(vmax, DT, amax=AMAX_PER_VMAX * vmax)
