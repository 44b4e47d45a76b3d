"""How finely a video is drawn, chosen from how large the scene appears in its frame.

A software renderer pays for every triangle, every line geom and every sample of every
frame. MuJoCo tessellates each cylinder into ``vis.quality.numslices`` facets around and
``numstacks`` along; the videos draw plans and trails as one line geom per segment and
rings as polygons. A robot three pixels wide gains nothing from 28 facets, a ring of one
pixel's radius nothing from 16 segments, and a knot that moves a line by a fraction of a
pixel nothing at all. :func:`choose_detail` decides, once per video, from the camera, the
frame size and the geoms' sizes in pixels (never from timings):

- facets around: the fewest whose polygon stays within ``SAGITTA_PX`` of the circle of the
  largest round geom in view, at least ``MIN_SLICES``, at most the model's own setting;
- facets along: ``FLAT_STACKS`` where the drawn round geoms are all cylinders (their caps
  and sides look the same with 2 as with 16), else the model's own setting;
- plans and trails: simplified to within ``LINE_TOL_PX`` (:mod:`pdmsim.polyline`);
- rings: as many segments as keep them within ``SAGITTA_PX`` of a circle, up to the count
  asked for; a ring whose hole would be under ``MIN_HOLE_PX`` is drawn as one flat disc;
- the off-screen buffer: the frame's own size (the model's may be 1920 x 1080; the frame
  is all that is read back).

``detail="full"`` keeps the model's settings and draws every overlay at full detail.
"""
from __future__ import annotations

import copy
import math
from dataclasses import dataclass

import mujoco
import numpy as np

from .overlay import camera_view, pixels_per_metre

DETAILS = ("auto", "full")
SAGITTA_PX = 0.1      # px: a polygon may fall this far inside its circle
LINE_TOL_PX = 0.25    # px: a simplified plan or trail stays this close to every point
MIN_SLICES = 8        # facets around a cylinder, at least
FLAT_STACKS = 2       # facets along a cylinder where no sphere or capsule is drawn
MIN_RING_SEGMENTS = 6
MIN_HOLE_PX = 1.0     # px: the radius of a ring's hole below which it is drawn as a disc
VISIBLE_GROUPS = 3    # MuJoCo draws geom groups 0..2 by default
_CURVED = [int(mujoco.mjtGeom.mjGEOM_SPHERE), int(mujoco.mjtGeom.mjGEOM_CAPSULE),
           int(mujoco.mjtGeom.mjGEOM_ELLIPSOID)]
_ROUND = [int(mujoco.mjtGeom.mjGEOM_CYLINDER)] + _CURVED


@dataclass(frozen=True)
class Detail:
    """The settings of one video.

    ``numslices``, ``numstacks``, ``offsamples``: MuJoCo's ``vis.quality`` for its context;
    ``buffer`` (width, height) of the off-screen framebuffer, or None for the model's;
    ``px_per_m``: pixels one metre spans (the largest anywhere in view; 0 where unknown);
    ``line_tol_m`` [m]: tolerance of the simplified plans and trails (0: every point);
    ``full``: rings keep the segment counts asked for.
    """
    numslices: int
    numstacks: int
    offsamples: int
    buffer: tuple[int, int] | None
    px_per_m: float
    line_tol_m: float
    full: bool

    def ring_segments(self, radius_m: float, line_px: float, wanted: int) -> int:
        """Segments for a ring of ``radius_m`` drawn with lines ``line_px`` wide, at most
        ``wanted``; 0: draw it as a disc (its hole would be under ``MIN_HOLE_PX``)."""
        if self.full or self.px_per_m <= 0:
            return int(wanted)
        r_px = radius_m * self.px_per_m
        if r_px - line_px / 2 < MIN_HOLE_PX:
            return 0
        return int(np.clip(polygon_sides(r_px), MIN_RING_SEGMENTS, wanted))

    def apply(self, model: mujoco.MjModel) -> mujoco.MjModel:
        """A copy of ``model`` with these settings (the caller's model is left as it is)."""
        model = copy.copy(model)
        q = model.vis.quality
        q.numslices, q.numstacks, q.offsamples = self.numslices, self.numstacks, self.offsamples
        if self.buffer is not None:
            model.vis.global_.offwidth, model.vis.global_.offheight = self.buffer
        return model


def polygon_sides(r_px: float) -> int:
    """The fewest sides of a regular polygon inscribed in a circle of ``r_px`` pixels whose
    edges stay within ``SAGITTA_PX`` of the circle."""
    if r_px <= SAGITTA_PX:
        return 3
    return max(3, math.ceil(math.pi / math.acos(1.0 - SAGITTA_PX / r_px)))


def model_detail(model: mujoco.MjModel) -> Detail:
    """The model's own settings, every overlay at full detail."""
    q = model.vis.quality
    return Detail(int(q.numslices), int(q.numstacks), int(q.offsamples), None, 0.0, 0.0, True)


def choose_detail(model: mujoco.MjModel, data: mujoco.MjData, cam_id: int, width: int,
                  height: int, detail: str = "auto") -> Detail:
    """The settings for a ``width`` x ``height`` video of ``model`` from camera ``cam_id``,
    the scene posed in ``data`` (after ``mj_fwdPosition``); ``detail`` "full" or a free camera
    (-1): :func:`model_detail`."""
    if detail not in DETAILS:
        raise ValueError(f"detail must be one of {DETAILS}, got {detail!r}")
    own = model_detail(model)
    if detail == "full" or cam_id < 0:
        return own
    view = camera_view(model, data, cam_id)
    shown = np.flatnonzero(model.geom_group < VISIBLE_GROUPS)
    round_ = shown[np.isin(model.geom_type[shown], _ROUND)]
    ppm = pixels_per_metre(view, data.geom_xpos[shown], height) if len(shown) else np.ones(1)
    px_per_m = float(ppm.max())  # the nearest geom: an orthographic view has one scale
    radii = np.where(model.geom_type[round_] == mujoco.mjtGeom.mjGEOM_ELLIPSOID,
                     model.geom_size[round_].max(axis=1), model.geom_size[round_][:, 0])
    r_px = float((radii * pixels_per_metre(view, data.geom_xpos[round_], height)).max()) \
        if len(round_) else 0.0
    slices = int(np.clip(polygon_sides(r_px), MIN_SLICES, own.numslices))
    curved = bool(np.isin(model.geom_type[round_], _CURVED).any())
    stacks = own.numstacks if curved else min(own.numstacks, FLAT_STACKS)
    return Detail(slices, stacks, own.offsamples, (int(width), int(height)), float(px_per_m),
                  LINE_TOL_PX / px_per_m, False)
