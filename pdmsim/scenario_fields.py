"""Field checks of the JSON formats: one value at a time, each refusal an ``InputError`` that
names where it is (``"file: agent 3: radius"``).

``number``, ``positive``, ``point`` and ``check_text`` read one value; ``check_keys`` one
object's keys; ``obstacle`` one entry of a scenario's ``obstacles`` list (a cylinder, a box or
a moving cylinder, as ``pdmsim.scenario`` describes them). The limits on every number are
here too, so that the scenario and the plan formats share them.
"""
from __future__ import annotations

import math
import unicodedata

import numpy as np

from .errors import InputError

TOL = 1e-6  # metres; the same tolerance as the constraint check
# Limits on one value (the scenario's others: ``pdmsim.scenario``); each message names the
# limit it enforces
MAX_ABS = 1e6            # |coordinate|, radius, vmax, dt [m, m/s, s]
MAX_NAME = 200           # characters of a name or family
MAX_PATH_POINTS = 1_000  # points of one moving cylinder's path

_OBSTACLE_KEYS = {"center", "radius"}
_CYLINDER_OPTIONAL = {"shape", "path"}
_BOX_KEYS = {"shape", "center", "size"}
_BOX_OPTIONAL = {"angle"}


def check_keys(obj, required: set, where: str, optional: set = frozenset()) -> None:
    """Refuse a non-object, an unknown key or a missing required key, naming ``where``."""
    if not isinstance(obj, dict):
        raise InputError(f"{where}: expected an object")
    unknown = sorted(set(obj) - required - optional)
    if unknown:
        raise InputError(f"{where}: unknown key {unknown[0]!r}")
    missing = sorted(required - set(obj))
    if missing:
        raise InputError(f"{where}: missing key {missing[0]!r}")


def check_text(x, where: str) -> str:
    """A name: a string of at most MAX_NAME characters, none of them a control character
    (newlines included) or a lone surrogate, so that it prints on one line and goes into
    MuJoCo's XML as it is."""
    if not isinstance(x, str):
        raise InputError(f"{where}: expected a string")
    if len(x) > MAX_NAME:
        raise InputError(f"{where}: {len(x)} characters, more than the limit {MAX_NAME}")
    bad = next((c for c in x if unicodedata.category(c) in ("Cc", "Cs")), None)
    if bad is not None:
        raise InputError(f"{where}: contains the control character {ascii(bad)}; names are one "
                         "line of printable text")
    return x


def number(x, where: str) -> float:
    if isinstance(x, bool) or not isinstance(x, (int, float)):
        raise InputError(f"{where}: expected a number, got {type(x).__name__}")
    if isinstance(x, float) and not math.isfinite(x):
        raise InputError(f"{where}: non-finite number {x}")
    if not abs(x) <= MAX_ABS:  # before float(): an integer may be too large for one
        shown = f"{x:.4g}" if isinstance(x, float) else f"an integer of {x.bit_length()} bits"
        raise InputError(f"{where}: {shown} is outside the limit |x| <= {MAX_ABS:g}")
    return float(x)


def positive(x, where: str) -> float:
    v = number(x, where)
    if v <= 0:
        raise InputError(f"{where}: must be positive, got {v:g}")
    return v


def point(x, where: str) -> np.ndarray:
    if not isinstance(x, (list, tuple)) or len(x) != 2:
        raise InputError(f"{where}: expected [x, y]")
    return np.array([number(x[0], where), number(x[1], where)])


def obstacle(o, w: str):
    """("cylinder", [x, y, r]), ("box", [cx, cy, w, h, angle]) or ("mover", (r, path (K, 3)))
    of one obstacle object; ``w`` names it ("file: obstacle k") in every refusal."""
    if not isinstance(o, dict):
        raise InputError(f"{w}: expected an object")
    shape = o.get("shape", "cylinder")
    if shape not in ("cylinder", "box"):
        raise InputError(f"{w}: shape: expected 'cylinder' or 'box', got {shape!r}")
    if shape == "box":
        check_keys(o, _BOX_KEYS, w, _BOX_OPTIONAL)
        c = point(o["center"], f"{w}: center")
        size = o["size"]
        if not isinstance(size, (list, tuple)) or len(size) != 2:
            raise InputError(f"{w}: size: expected [w, h]")
        wh = [positive(v, f"{w}: size") for v in size]
        angle = number(o.get("angle", 0.0), f"{w}: angle")
        return "box", [c[0], c[1], wh[0], wh[1], angle]
    check_keys(o, _OBSTACLE_KEYS, w, _CYLINDER_OPTIONAL)
    c = point(o["center"], f"{w}: center")
    r = positive(o["radius"], f"{w}: radius")
    if "path" not in o:
        return "cylinder", [c[0], c[1], r]
    path = o["path"]
    if not isinstance(path, list) or not path:
        raise InputError(f"{w}: path: expected a non-empty list of [t, x, y]")
    if len(path) > MAX_PATH_POINTS:
        raise InputError(f"{w}: path: {len(path)} points, more than the limit {MAX_PATH_POINTS}")
    pts = []
    for q, pt in enumerate(path):
        if not isinstance(pt, (list, tuple)) or len(pt) != 3:
            raise InputError(f"{w}: path: point {q}: expected [t, x, y]")
        pts.append([number(v, f"{w}: path: point {q}") for v in pt])
    pts = np.array(pts)
    if pts[0, 0] < 0:
        raise InputError(f"{w}: path: point 0: time {pts[0, 0]:g} s is before the plan's start (t >= 0)")
    back = np.flatnonzero(np.diff(pts[:, 0]) <= 0)
    if back.size:
        q = int(back[0]) + 1
        raise InputError(f"{w}: path: point {q}: times must increase, got {pts[q, 0]:g} s after {pts[q - 1, 0]:g} s")
    if np.linalg.norm(c - pts[0, 1:]) > TOL:
        raise InputError(f"{w}: center: {c.tolist()} must equal the path's first point "
                         f"{pts[0, 1:].tolist()} (where the cylinder starts)")
    return "mover", (r, pts)
