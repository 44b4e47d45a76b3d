"""What the videos draw on top of MuJoCo's scene: lines, rings, crosses and text.

Lines and rings are extra ``mjGEOM_LINE`` geoms appended to a frame's ``MjvScene`` (GL
lines: on a software renderer they cost far less than capsules), a ring too small to show
its hole a flat disc, always within the scene's free geom slots. Text is drawn on the rendered image with Pillow at the pixel where
:func:`project` puts a world point, for the orthographic and the perspective cameras alike.
"""
from __future__ import annotations

import mujoco
import numpy as np

_IDENTITY = np.eye(3).ravel()
_ZERO = np.zeros(3)
CIRCLE_SEGMENTS = 24
DISC_HALF_HEIGHT = 0.0002  # m: a flat disc drawn in place of a ring too small to show its hole


def free_slots(scene: mujoco.MjvScene) -> int:
    return int(scene.maxgeom - scene.ngeom)


def add_segments(scene: mujoco.MjvScene, a: np.ndarray, b: np.ndarray, rgba, px: float) -> int:
    """Append line segments a[k] -> b[k] (K, 3) [m], ``px`` pixels wide, in ``rgba`` (4,) or
    one per segment (K, 4); as many as the scene has free slots for. Returns how many were
    added."""
    rgba = np.asarray(rgba, dtype=np.float32)
    k = min(len(a), free_slots(scene))
    colors = np.broadcast_to(rgba, (k, 4)) if rgba.ndim == 1 else rgba[:k]
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    for p, q, c in zip(a[:k], b[:k], colors):
        geom = scene.geoms[scene.ngeom]
        mujoco.mjv_initGeom(geom, mujoco.mjtGeom.mjGEOM_LINE, _ZERO, p, _IDENTITY, c)
        mujoco.mjv_connector(geom, mujoco.mjtGeom.mjGEOM_LINE, px, p, q)
        scene.ngeom += 1
    return k


def add_discs(scene: mujoco.MjvScene, centers_xy: np.ndarray, radii: np.ndarray, z,
              rgba) -> int:
    """Append flat discs (cylinders ``DISC_HALF_HEIGHT`` thick) of ``radii`` (K,) [m] about
    ``centers_xy`` (K, 2) at height ``z`` [m] (one, or (K,)), in ``rgba`` (4,) or (K, 4); as
    many as fit. Returns how many were added."""
    rgba = np.asarray(rgba, dtype=np.float32)
    k = min(len(centers_xy), free_slots(scene))
    colors = np.broadcast_to(rgba, (k, 4)) if rgba.ndim == 1 else rgba[:k]
    pos = np.column_stack([np.asarray(centers_xy, dtype=float).reshape(-1, 2)[:k],
                           np.broadcast_to(np.asarray(z, dtype=float), (len(centers_xy),))[:k]])
    size = np.zeros((k, 3))
    size[:, 0], size[:, 1] = np.asarray(radii, dtype=float)[:k], DISC_HALF_HEIGHT
    for p, sz, c in zip(pos, size, colors):
        geom = scene.geoms[scene.ngeom]
        mujoco.mjv_initGeom(geom, mujoco.mjtGeom.mjGEOM_CYLINDER, sz, p, _IDENTITY, c)
        scene.ngeom += 1
    return k


def add_circle(scene, center_xy, radius: float, z: float, rgba, px: float,
               segments: int = CIRCLE_SEGMENTS) -> bool:
    """A circle of ``radius`` [m] about ``center_xy`` at height ``z``; False if it did not fit."""
    if free_slots(scene) < segments:
        return False
    ang = np.linspace(0.0, 2 * np.pi, segments + 1)
    pts = np.column_stack([center_xy[0] + radius * np.cos(ang), center_xy[1] + radius * np.sin(ang),
                           np.full(segments + 1, z)])
    add_segments(scene, pts[:-1], pts[1:], rgba, px)
    return True


def add_cross(scene, center_xy, half: float, z: float, rgba, px: float) -> bool:
    """An X of half-width ``half`` [m] about ``center_xy``; False if it did not fit."""
    if free_slots(scene) < 2:
        return False
    x, y = center_xy
    a = np.array([[x - half, y - half, z], [x - half, y + half, z]])
    b = np.array([[x + half, y + half, z], [x + half, y - half, z]])
    add_segments(scene, a, b, rgba, px)
    return True


def add_polylines(scene, paths: np.ndarray, colors: np.ndarray, px: float, z: float,
                  max_segments: int, knots: np.ndarray | None = None) -> int:
    """Each agent's polyline through ``paths`` (K, N, 2) [m] at height ``z``, in ``colors``
    (N, 4). ``knots`` (K, N) bool: the points each line goes through (default all; point 0
    and point K-1 always). An agent with more than ``max_segments`` segments, or than its
    share of the free slots, keeps that many, its knots spread evenly (the first and the
    last kept); segments of zero length are left out. Returns the segments added."""
    n_points, n_agents = paths.shape[:2]
    if n_points < 2 or n_agents == 0:
        return 0
    mask = np.ones((n_points, n_agents), dtype=bool) if knots is None else knots[:n_points].copy()
    mask[0] = mask[-1] = True
    counts = mask.sum(axis=0) - 1  # segments per agent
    cap = _segment_cap(counts, min(int(max_segments), free_slots(scene)), free_slots(scene))
    if cap < 1:
        return 0
    for i in np.flatnonzero(counts > cap):  # thinned evenly among its own knots
        idx = np.flatnonzero(mask[:, i])
        mask[:, i] = False
        mask[idx[np.unique(np.round(np.linspace(0, len(idx) - 1, cap + 1)).astype(int))], i] = True
    agent, k = np.nonzero(mask.T)              # knots sorted by agent, then by time
    same = agent[1:] == agent[:-1]
    a_idx, b_idx, who = k[:-1][same], k[1:][same], agent[:-1][same]
    a_pts, b_pts = paths[a_idx, who], paths[b_idx, who]
    moving = np.linalg.norm(b_pts - a_pts, axis=1) > 1e-9
    zs = np.full((int(moving.sum()), 1), z)
    return add_segments(scene, np.hstack([a_pts[moving], zs]), np.hstack([b_pts[moving], zs]),
                        np.asarray(colors, dtype=np.float32)[who[moving]], px)


def _segment_cap(counts: np.ndarray, max_segments: int, free: int) -> int:
    """The largest cap <= ``max_segments`` with sum(min(counts, cap)) <= ``free``."""
    lo, hi = 0, max(0, int(max_segments))
    while lo < hi:
        mid = (lo + hi + 1) // 2
        if np.minimum(counts, mid).sum() <= free:
            lo = mid
        else:
            hi = mid - 1
    return lo


# ---------------------------------------------------------------------------- pixels

def camera_view(model: mujoco.MjModel, data: mujoco.MjData, cam_id: int):
    """(position (3,), rotation (3, 3) camera axes as columns, fovy, orthographic) of a
    camera after ``mj_fwdPosition``; ``cam_id`` -1 (the free camera) is not supported."""
    pos = np.array(data.cam_xpos[cam_id])
    rot = np.array(data.cam_xmat[cam_id]).reshape(3, 3)
    ortho = int(model.cam_projection[cam_id]) == int(mujoco.mjtProjection.mjPROJ_ORTHOGRAPHIC)
    return pos, rot, float(model.cam_fovy[cam_id]), ortho


def project(view, points: np.ndarray, width: int, height: int) -> np.ndarray:
    """(K, 2) pixel (column, row) of world points (K, 3) [m] seen by ``view``
    (:func:`camera_view`); MuJoCo's cameras look along their -z axis, y up."""
    pos, rot, fovy, ortho = view
    p = (np.asarray(points, dtype=float) - pos) @ rot  # camera coordinates (K, 3)
    if ortho:
        scale = height / fovy  # fovy is the vertical extent [m]
        u, v = p[:, 0] * scale, p[:, 1] * scale
    else:
        f = (height / 2) / np.tan(np.radians(fovy) / 2)
        depth = np.maximum(-p[:, 2], 1e-9)
        u, v = f * p[:, 0] / depth, f * p[:, 1] / depth
    return np.column_stack([width / 2 + u, height / 2 - v])


def pixels_per_metre(view, at: np.ndarray, height: int):
    """How many pixels one metre spans at world point ``at`` (3,) (a float), or at each of
    the points (K, 3) (a (K,) array)."""
    pos, rot, fovy, ortho = view
    at = np.asarray(at, dtype=float)
    if ortho:
        ppm = np.full(at.shape[:-1], height / fovy)
    else:
        depth = np.maximum(-((at - pos) @ rot)[..., 2], 1e-9)
        ppm = (height / 2) / np.tan(np.radians(fovy) / 2) / depth
    return float(ppm) if at.ndim == 1 else ppm


def draw_texts(image: np.ndarray, items: list, corner: str | None = None) -> np.ndarray:
    """``image`` (H, W, 3) uint8 with ``items`` drawn: (column, row, text, size px, fill rgb)
    centred at the pixel, white-on-dark outlined so they read on any colour; ``corner``
    text goes in the top-left on a dark box (the clock)."""
    from PIL import Image, ImageDraw

    if not items and not corner:
        return image
    pil = Image.fromarray(image)
    draw = ImageDraw.Draw(pil)
    for u, v, text, size, fill in items:
        font = _font(int(size))
        draw.text((float(u), float(v)), text, fill=fill, font=font, anchor="mm",
                  stroke_width=max(1, int(size) // 8), stroke_fill=(20, 20, 20))
    if corner:
        size = max(10, image.shape[0] // 22)
        font = _font(size)
        pad = max(2, size // 4)
        box = draw.textbbox((pad, pad), corner, font=font)
        draw.rectangle((0, 0, box[2] + pad, box[3] + pad), fill=(20, 20, 20))
        draw.text((pad, pad), corner, fill=(255, 255, 255), font=font)
    return np.asarray(pil)


_FONTS: dict = {}


def _font(size: int):
    from PIL import ImageFont

    if size not in _FONTS:
        try:
            _FONTS[size] = ImageFont.load_default(size=size)
        except (TypeError, OSError):  # a Pillow without FreeType: its fixed bitmap font
            _FONTS[size] = ImageFont.load_default()
    return _FONTS[size]
