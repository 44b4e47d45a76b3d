"""Generator families with boxes and moving cylinders: ``warehouse``, ``rooms``, ``crossing``.

Registered in ``pdmsim.generators``' family table (``generate("warehouse", seed)``); each
builder takes (rng, n_agents, n_obstacles) and returns the Scenario's keyword arguments, or
None for a draw to redo. The setting is the generators' (``pdmsim.generator_setting``): unit
square, H = 64, dt = 0.1 s, radius 0.025 m, vmax 0.5 m/s, amax = 4 s^-1 x vmax, every start
and goal MARGIN clear of everything.

- ``warehouse``: rows of shelves (boxes 0.24-0.30 m x 0.04-0.06 m) in two columns with a
  main aisle between and side aisles along the walls; ``n_obstacles`` shelves (default 8,
  2 to 12), the rows spread evenly over the height. Agents start and end in the aisles,
  at least 0.4 m apart, each with a free path (for the disc plus the planners' margin, the
  tracker's error bound ``TRACK``) that its speed budget covers 1.3 times.
- ``rooms``: four rooms, walls 0.03 m thick along the two midlines, one door (0.14 m
  wide, placed at random) in each half-wall; ``n_obstacles`` cylinders of clutter
  (default 2, 0 to 8) inside the rooms. Every agent's goal is in another room than its start.
- ``crossing``: ``n_obstacles`` moving cylinders (default 6, 1 to 12, radius 0.03-0.045 m)
  shuttle along three horizontal lanes (y = 0.35, 0.5, 0.65) between x = 0.08 and 0.92 at
  0.12-0.25 m/s, turning at the ends; agents start below the lanes and end above them, or
  the reverse. Starts and goals lie outside the lanes' band, clear of every mover always.

Free paths among boxes are searched on an occupancy grid (cells of r/3, 8-connected, no
corner cutting); that length overestimates the shortest path by up to 8 %, so the budget
test is conservative.
"""
from __future__ import annotations

import math

import numpy as np

from .generator_setting import AMAX_PER_VMAX, DT, MARGIN, SLACK_PATH, SLACK_STRAIGHT, VMAX, tracking_margin
from .generator_setting import HORIZON as H, RADIUS as R
from .geometry import box_signed_distance
from .solvability import FreeSpace

# m: the planners' margin of these robots, their tracker's error bound (pdmsim.margins)
TRACK = float(tracking_margin(VMAX))
PAIR_TRIES = 60
MIN_DIST = 0.4          # m between an agent's start and goal (warehouse, rooms)
WALL = 0.03             # m: room walls' thickness
DOOR = 0.14             # m: door width (two discs side by side, with margins)
LANES = (0.35, 0.5, 0.65)
BAND = (0.26, 0.74)     # crossing: starts and goals lie outside this band of y

# (default, min, max) counts, as pdmsim.generators' tables
AGENT_LIMITS = {"warehouse": (6, 1, 16), "rooms": (4, 1, 12), "crossing": (6, 1, 16)}
OBSTACLE_LIMITS = {"warehouse": (8, 2, 12), "rooms": (2, 0, 8), "crossing": (6, 1, 12)}
PREFIX = {"warehouse": "wh", "rooms": "rm", "crossing": "cx"}


def _square():
    return np.array([[0.0, 0.0], [1.0, 1.0]])


def _parts(starts, goals, oc=(), orad=(), boxes=(), mover_radii=(), mover_paths=()):
    n = len(starts)
    vmax = np.full(n, VMAX)
    return dict(workspace=_square(), horizon=H, dt=DT, starts=np.asarray(starts, float),
                goals=np.asarray(goals, float), radii=np.full(n, R), vmax=vmax,
                amax=AMAX_PER_VMAX * vmax,
                obstacle_centers=np.asarray(oc, float).reshape(-1, 2),
                obstacle_radii=np.asarray(orad, float).reshape(-1),
                boxes=np.asarray(boxes, float).reshape(-1, 5),
                mover_radii=np.asarray(mover_radii, float), mover_paths=tuple(mover_paths))


# ---------------------------------------------------------------- static free space


def _free_space(boxes, oc, orad, rad):
    """The free space of a disc of radius ``rad`` among boxes and cylinders in the unit square."""
    return FreeSpace(_square(), np.asarray(oc, float).reshape(-1, 2), np.asarray(orad, float).reshape(-1),
                     rad, boxes=np.asarray(boxes, float).reshape(-1, 5))


def _path_lengths(space, s, goals) -> np.ndarray:
    """(G,) grid path lengths [m] from point s to each of goals (G, 2) (inf where cut off),
    plus one cell diagonal for the ends' offsets from their cell centres."""
    return space.grid_lengths(s, goals) + space.cell * math.sqrt(2)


def _clear(c, boxes, oc, orad, taken):
    """(K,) bool: discs of R at points c (K, 2) keep MARGIN from walls, boxes, cylinders, ``taken``."""
    need = R + MARGIN
    ok = np.all((c >= need) & (c <= 1.0 - need), axis=1)
    if len(boxes):
        ok &= box_signed_distance(c, np.asarray(boxes)).min(axis=1) >= need
    if len(orad):
        ok &= (np.linalg.norm(c[:, None] - np.asarray(oc), axis=-1) - np.asarray(orad)).min(axis=1) >= need
    taken = np.asarray(taken, float).reshape(-1, 2)
    if len(taken):
        ok &= np.linalg.norm(c[:, None] - taken, axis=-1).min(axis=1) >= 2 * R + MARGIN
    return ok


def _agents_among(rng, n, boxes, oc, orad, start_ok=None, pair_ok=None):
    """Draw n start/goal pairs clear of the static obstacles, each with a free path its budget
    covers SLACK_PATH times (and the straight line SLACK_STRAIGHT times); None if one fails."""
    space = _free_space(boxes, oc, orad, R + TRACK)
    reach = (H - 1) * VMAX * DT
    starts, goals = [], []
    for _ in range(n):
        for _ in range(PAIR_TRIES):
            c = rng.uniform(0.0, 1.0, (64, 2))
            ok = _clear(c, boxes, oc, orad, starts) & (True if start_ok is None else start_ok(c))
            if not ok.any():
                continue
            s = c[np.flatnonzero(ok)[0]]
            c = rng.uniform(0.0, 1.0, (64, 2))
            ok = _clear(c, boxes, oc, orad, goals) & (np.linalg.norm(c - s, axis=1) >= MIN_DIST)
            ok &= SLACK_STRAIGHT * np.linalg.norm(c - s, axis=1) <= reach
            if pair_ok is not None:
                ok &= pair_ok(s, c)
            idx = np.flatnonzero(ok)[:8]
            if not idx.size:
                continue
            length = _path_lengths(space, s, c[idx])
            good = np.flatnonzero(SLACK_PATH * length <= reach)
            if good.size:
                starts.append(s)
                goals.append(c[idx[good[0]]])
                break
        else:
            return None
    return np.array(starts), np.array(goals)


# ---------------------------------------------------------------- families


def warehouse(rng, n, m):
    rows = int(math.ceil(m / 2))
    pitch = 1.0 / (rows + 1)
    boxes = []
    for k in range(m):
        row, col = divmod(k, 2)
        w, h = rng.uniform(0.24, 0.30), rng.uniform(0.04, min(0.06, pitch - 2 * R - 4 * MARGIN - 0.02))
        cx = (0.3 if col == 0 else 0.7) + rng.uniform(-0.02, 0.02)
        cy = pitch * (row + 1) + rng.uniform(-0.01, 0.01)
        boxes.append([cx, cy, w, h, 0.0])
    agents = _agents_among(rng, n, boxes, (), ())
    return None if agents is None else _parts(*agents, boxes=boxes)


def _room_walls(rng):
    """Boxes of the two midline walls, each half with one door (centre drawn at random)."""
    boxes = []
    for vertical in (True, False):
        cuts = [0.0]
        for lo in (0.0, 0.5):  # one door in each half, away from the border and the crossing
            d = rng.uniform(lo + 0.06 + DOOR / 2, lo + 0.5 - WALL - DOOR / 2 - 0.02)
            cuts += [d - DOOR / 2, d + DOOR / 2]
        cuts.append(1.0)
        for a, b in zip(cuts[::2], cuts[1::2]):
            mid, length = 0.5 * (a + b), b - a
            boxes.append([0.5, mid, WALL, length, 0.0] if vertical else [mid, 0.5, length, WALL, 0.0])
    return boxes


def rooms(rng, n, m):
    boxes = _room_walls(rng)
    orad = rng.uniform(0.03, 0.05, m)
    quad = rng.integers(0, 4, m)
    oc = np.stack([0.25 + 0.5 * (quad % 2), 0.25 + 0.5 * (quad // 2)], 1) + rng.uniform(-0.12, 0.12, (m, 2))

    def other_room(s, c):
        return ((c[:, 0] > 0.5) != (s[0] > 0.5)) | ((c[:, 1] > 0.5) != (s[1] > 0.5))

    agents = _agents_among(rng, n, boxes, oc, orad, pair_ok=other_room)
    return None if agents is None else _parts(*agents, oc=oc, orad=orad, boxes=boxes)


def shuttle_path(x0: float, y: float, speed: float, direction: int, lo: float, hi: float,
                 until: float) -> np.ndarray:
    """(K, 3) [t, x, y]: a centre at (x0, y) moving along x at ``speed`` in ``direction``
    (+1 / -1), turning at lo and hi, from t = 0 until ``until`` [s]."""
    pts, t, x, d = [[0.0, x0, y]], 0.0, x0, direction
    while t < until:
        end = hi if d > 0 else lo
        t += abs(end - x) / speed
        x, d = end, -d
        pts.append([t, x, y])
    return np.array(pts)


def crossing(rng, n, m):
    T = (H - 1) * DT
    radii = rng.uniform(0.03, 0.045, m)
    paths = []
    lane = rng.permutation(np.arange(m) % len(LANES))
    for k in range(m):
        lo, hi = 0.08 + radii[k], 0.92 - radii[k]
        paths.append(shuttle_path(rng.uniform(lo, hi), LANES[lane[k]], rng.uniform(0.12, 0.25),
                                  int(rng.choice([-1, 1])), lo, hi, T + 1.0))

    def outside_band(c):
        return (c[:, 1] <= BAND[0] - R - MARGIN) | (c[:, 1] >= BAND[1] + R + MARGIN)

    def across(s, c):
        return outside_band(c) & ((c[:, 1] > 0.5) != (s[1] > 0.5))

    agents = _agents_among(rng, n, (), (), (), start_ok=outside_band, pair_ok=across)
    return None if agents is None else _parts(*agents, mover_radii=radii, mover_paths=paths)


BUILDERS = {"warehouse": warehouse, "rooms": rooms, "crossing": crossing}
