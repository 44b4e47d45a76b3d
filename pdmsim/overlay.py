"""What the videos draw on top of MuJoCo's scene: lines, rings, crosses and text.

Lines and rings are extra ``mjGEOM_LINE`` geoms appended to a frame's ``MjvScene`` (GL
lines: on a software renderer they cost far less than capsules), always within the scene's
free geom slots. Text is drawn on the rendered image with Pillow at the pixel where
:func:`project` puts a world point, for the orthographic and the perspective cameras alike.
"""
from __future__ import annotations

import mujoco
import numpy as np

_IDENTITY = np.eye(3).ravel()
_ZERO = np.zeros(3)
CIRCLE_SEGMENTS = 24


def free_slots(scene: mujoco.MjvScene) -> int:
    return int(scene.maxgeom - scene.ngeom)


def add_segments(scene: mujoco.MjvScene, a: np.ndarray, b: np.ndarray, rgba, px: float) -> int:
    """Append line segments a[k] -> b[k] (K, 3) [m], ``px`` pixels wide, in ``rgba``; as many
    as the scene has free slots for. Returns how many were added."""
    rgba = np.asarray(rgba, dtype=np.float32)
    k = min(len(a), free_slots(scene))
    for p, q in zip(a[:k], b[:k]):
        geom = scene.geoms[scene.ngeom]
        mujoco.mjv_initGeom(geom, mujoco.mjtGeom.mjGEOM_LINE, _ZERO, p, _IDENTITY, rgba)
        mujoco.mjv_connector(geom, mujoco.mjtGeom.mjGEOM_LINE, px, p, q)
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
                  max_segments: int) -> None:
    """Each agent's polyline through ``paths`` (K, N, 2) [m] at height ``z``, in ``colors``
    (N, 4), subsampled to at most ``max_segments`` per agent and to the free slots; knots are
    spread evenly and always include the first and the last point."""
    n_points, n_agents = paths.shape[:2]
    if n_points < 2:
        return
    per_agent = min(max_segments, free_slots(scene) // max(n_agents, 1))
    if per_agent < 1:
        return
    knots = np.unique(np.round(np.linspace(0, n_points - 1, min(n_points, per_agent + 1))))
    pts = np.concatenate([paths[knots.astype(int)], np.full((len(knots), n_agents, 1), z)], axis=2)
    seg_from, seg_to = pts[:-1], pts[1:]
    moving = np.linalg.norm(seg_to - seg_from, axis=2) > 1e-9  # (K-1, N)
    for i in range(n_agents):
        keep = moving[:, i]
        add_segments(scene, seg_from[keep, i], seg_to[keep, i], colors[i], px)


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


def pixels_per_metre(view, at: np.ndarray, height: int) -> float:
    """How many pixels one metre spans at world point ``at`` (3,)."""
    pos, rot, fovy, ortho = view
    if ortho:
        return height / fovy
    depth = max(float(-((np.asarray(at) - pos) @ rot)[2]), 1e-9)
    return (height / 2) / np.tan(np.radians(fovy) / 2) / depth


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
