"""The marks a video draws over MuJoCo's scene, laid out once per video and added per frame.

- starts: a ring in the agent's colour on its ``start_{i}`` marker; where the ring could not
  show its hole (:meth:`pdmsim.render_detail.Detail.ring_segments`), the marker itself is
  drawn opaque in the agent's colour and as wide as the ring would be, so it costs no geom;
- goals: a cross on each ``goal_{i}`` marker;
- contact rings: a red ring inside a dark casing, or where that is too small to show its
  hole a red disc in a dark rim, as wide as the ring, those in the same pixel drawn once;
- numbers: each agent's and obstacle's index on its top where the disc is large enough.

Lines go in through :func:`pdmsim.overlay.add_segments`, discs through
:func:`pdmsim.overlay.add_discs`, always within the scene's free geom slots.
"""
from __future__ import annotations

import mujoco
import numpy as np

from . import overlay

ENDPOINT_Z = 0.003       # m: start rings and goal crosses, above the flat markers
RING_SEGMENTS = 24       # line segments per contact ring (at most: fewer where it is small)
START_RING_SEGMENTS = 16
RING_RGBA = np.array([1.0, 0.05, 0.05, 1.0], dtype=np.float32)
RING_CASING_RGBA = np.array([0.05, 0.05, 0.05, 1.0], dtype=np.float32)
DISC_LIFT = 0.0005       # m: a contact disc's red face above its casing
MIN_LABEL_PX = 8.0       # a disc smaller than this (radius in pixels) gets no number


class EndpointMarks:
    """Start rings and goal crosses of one video, as one batch of line segments.

    ``model``: the video's own copy (its start markers may be recoloured here);
    ``starts``, ``goals``: geom ids; ``colors`` (N, 4) rgba; ``px``: line width [px];
    ``chosen``: the video's ``Detail``.
    """

    def __init__(self, model: mujoco.MjModel, starts: list, goals: list, colors: np.ndarray,
                 px: float, chosen) -> None:
        a, b, rgba = [], [], []
        for i, gid in enumerate(starts[: len(colors)]):
            r = float(model.geom_size[gid][0])
            n = chosen.ring_segments(r, px, START_RING_SEGMENTS)
            if n == 0:  # the marker becomes the mark
                model.geom_rgba[gid] = colors[i]
                model.geom_size[gid][0] = r + 0.5 * px / chosen.px_per_m
                continue
            ang = np.linspace(0.0, 2 * np.pi, n + 1)
            c = model.geom_pos[gid][:2]
            pts = np.column_stack([c[0] + r * np.cos(ang), c[1] + r * np.sin(ang),
                                   np.full(n + 1, ENDPOINT_Z)])
            a.append(pts[:-1])
            b.append(pts[1:])
            rgba.append(np.tile(colors[i], (n, 1)))
        for i, gid in enumerate(goals[: len(colors)]):
            (x, y), d = model.geom_pos[gid][:2], 0.55 * float(model.geom_size[gid][0])
            a.append([[x - d, y - d, ENDPOINT_Z], [x - d, y + d, ENDPOINT_Z]])
            b.append([[x + d, y + d, ENDPOINT_Z], [x + d, y - d, ENDPOINT_Z]])
            rgba.append(np.tile(colors[i], (2, 1)))
        self.a = np.concatenate(a) if a else np.zeros((0, 3))
        self.b = np.concatenate(b) if b else np.zeros((0, 3))
        self.rgba = np.concatenate(rgba).astype(np.float32) if rgba else np.zeros((0, 4))
        self.px = px

    def add(self, scene: mujoco.MjvScene) -> None:
        overlay.add_segments(scene, self.a, self.b, self.rgba, self.px)


def add_contact_rings(scene: mujoco.MjvScene, rings: np.ndarray, px: float, chosen) -> None:
    """A red circle inside a dark one (``px`` pixels wide, the red 1.5 x) per row
    (x, y, radius, z) of ``rings``, in order, as far as the free geom slots allow; where
    a ring is too small to show its hole, a dark disc as wide as the red ring would be with a
    red one ``px`` / 2 narrower on it, and discs whose centres fall in the same pixel only
    once."""
    rings = np.asarray(rings, dtype=float).reshape(-1, 4)
    n = np.array([chosen.ring_segments(r, 1.5 * px, RING_SEGMENTS) for r in rings[:, 2]], dtype=int)
    small = rings[n == 0]
    if len(small):
        _, first = np.unique(np.round(small[:, :2] * chosen.px_per_m), axis=0, return_index=True)
        small = small[np.sort(first)]
        if overlay.free_slots(scene) < 2 * len(small):
            small = small[: overlay.free_slots(scene) // 2]
        outer = small[:, 2] + 0.75 * px / chosen.px_per_m  # the red ring's outer edge
        overlay.add_discs(scene, small[:, :2], outer, small[:, 3], RING_CASING_RGBA)
        overlay.add_discs(scene, small[:, :2], outer - 0.5 * px / chosen.px_per_m,
                          small[:, 3] + DISC_LIFT, RING_RGBA)
    for (x, y, r, z), k in zip(rings[n > 0], n[n > 0]):
        if overlay.free_slots(scene) < 2 * k:
            return
        overlay.add_circle(scene, (x, y), r * 1.12, z, RING_CASING_RGBA, px, k)
        overlay.add_circle(scene, (x, y), r, z, RING_RGBA, px * 1.5, k)


def numbers(model, data, cam_id: int, width: int, height: int, agents: list,
            obstacles: list) -> list:
    """(column, row, text, size px, fill) of each agent's and obstacle's number, at the top
    of its geom (its index among the ``agent_``/``obstacle_`` geoms), where its disc is at
    least ``MIN_LABEL_PX`` pixels in radius and in the frame."""
    view = overlay.camera_view(model, data, cam_id)
    out = []
    for ids, fill in ((obstacles, (235, 235, 235)), (agents, (255, 255, 255))):
        ids = np.asarray(ids, dtype=int)
        index = np.flatnonzero(ids >= 0)
        g = ids[index]
        if not len(g):
            continue
        box = model.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX
        size = model.geom_size[g]
        top = np.array(data.geom_xpos[g])
        top[:, 2] += np.where(box, size[:, 2], size[:, 1])
        uv = overlay.project(view, top, width, height)
        # a box's label is sized by its area, so thin walls get one
        half = np.where(box, np.sqrt(size[:, 0] * size[:, 1]), size[:, 0])
        r_px = half * overlay.pixels_per_metre(view, top, height)
        shown = (r_px >= MIN_LABEL_PX) & (uv[:, 0] >= 0) & (uv[:, 0] < width) \
            & (uv[:, 1] >= 0) & (uv[:, 1] < height)
        for k in np.flatnonzero(shown):
            out.append((uv[k, 0], uv[k, 1], str(int(index[k])),
                        max(8, min(18, 1.1 * r_px[k])), fill))
    return out


def trail_px(model, agents: list, height: int, chosen) -> float:
    """The default trail width [px]: height / 100, at least 1.5; where the detail is chosen
    for the frame, at most the smallest agent's radius in pixels (at least 1), so a small
    disc is not hidden under its own trail."""
    px = max(1.5, height / 100)
    drawn = [g for g in agents if g >= 0]
    if chosen.full or chosen.px_per_m <= 0 or not drawn:
        return px
    return min(px, max(1.0, float(model.geom_size[drawn, 0].min()) * chosen.px_per_m))
