"""Off-screen rendering of recorded MuJoCo states to frames, and of executions to videos.

- :func:`iter_frames` / :func:`render_frames`: qpos frames (F, nq) -> RGB images
  (F, height, width, 3) uint8 from a named camera, with optional overlays: agent trails,
  the planned paths, start rings and goal crosses, contact rings, agent and obstacle
  numbers, and a clock (:mod:`pdmsim.frame_marks` lays them out, :mod:`pdmsim.overlay`
  draws them), each only as finely as the frame can show (:mod:`pdmsim.render_detail`);
  :func:`frame_detail` says which settings a video gets.
- :func:`pdmsim.playback.render_execution` / ``execution_frames``: an ``Execution`` of a
  ``World`` -> a real-time video whose clock starts at t = 0, framed so the whole arena and
  its walls are in view (``pdmsim.video.write_video`` writes the file).

The GL backend is chosen by :mod:`pdmsim.gl` before mujoco is imported.
"""
from __future__ import annotations

from . import gl  # first: it sets MUJOCO_GL before mujoco is imported

import copy
from typing import Iterator

import mujoco
import numpy as np

from . import frame_marks, overlay
from .errors import InputError
from .polyline import knots_upto, stream_knots
from .render_detail import DETAILS, Detail, choose_detail
from .video import VIDEO_SUFFIXES, write_video  # noqa: F401  (re-exported)

MAX_TRAIL_SEGMENTS = 64  # per agent and frame: trails stay cheap and far under scene.maxgeom
TRAIL_Z = 0.005          # m: above the floor markers (~1.5 mm), below agent tops
PLAN_Z = 0.004           # m: the planned path, just under the trail
PLAN_WHITE = 0.55        # the planned path: the agent's colour mixed this much with white
ARENA_BORDER = 1.04      # the fitted top view spans the arena and its walls plus 2 % a side


# --------------------------------------------------------------------------------------------
# Frames

def agent_rgba(model: mujoco.MjModel, n_agents: int) -> np.ndarray:
    """(n_agents, 4) rgba in 0..1 of each agent's geom (see ``_agent_geoms``), its material's
    colour when it has one; grey for an agent the model does not name."""
    colors = np.tile(np.array([0.6, 0.6, 0.6, 1.0]), (n_agents, 1))
    for i, gid in enumerate(_agent_geoms(model, n_agents)):
        if gid >= 0:
            mat = model.geom_matid[gid]
            colors[i] = model.mat_rgba[mat] if mat >= 0 else model.geom_rgba[gid]
    return colors


def _agent_geoms(model: mujoco.MjModel, n_agents: int) -> list[int]:
    """Geom id of agent i as drawn: the geom named ``agent_{i}_visual``, else ``agent_{i}``,
    else body ``agent_{i}``'s first geom, else -1."""
    out = []
    for i in range(n_agents):
        gid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, f"agent_{i}_visual")
        if gid < 0:
            gid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, f"agent_{i}")
        if gid < 0:
            bid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, f"agent_{i}")
            ids = np.flatnonzero(model.geom_bodyid == bid) if bid >= 0 else []
            gid = int(ids[0]) if len(ids) else -1
        out.append(int(gid))
    return out


def _named_geoms(model: mujoco.MjModel, prefix: str) -> list[int]:
    """Ids of the geoms ``{prefix}0``, ``{prefix}1``, ... in index order, up to the first gap."""
    out = []
    while True:
        gid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, f"{prefix}{len(out)}")
        if gid < 0:
            return out
        out.append(int(gid))


def iter_frames(model: mujoco.MjModel, qpos_frames: np.ndarray, *, camera: str | int = "top",
                width: int = 320, height: int = 240, trails: np.ndarray | None = None,
                trail_colors: np.ndarray | None = None, trail_px: float | None = None,
                trail_z: float | None = None,
                max_trail_segments: int = MAX_TRAIL_SEGMENTS, rings: list | None = None,
                labels: list | None = None, plan: np.ndarray | None = None,
                endpoints: bool = False, numbers: bool = False,
                fit_arena: bool = False, mocap: np.ndarray | None = None,
                detail: str = "auto") -> Iterator[np.ndarray]:
    """Yield one (height, width, 3) uint8 RGB image per row of ``qpos_frames`` (F, nq).

    ``rings``: per frame, a (K, 4) array of red rings to draw (x, y, radius, z) [m], e.g.
    where contacts happen (red inside a dark casing: seen on any robot's colour);
    ``labels``: per frame, a text drawn in the top-left corner (e.g. the time).

    ``trails`` (F, N, 2) are the agents' xy positions [m] at the frames; frame f draws each
    agent's path over frames 0..f as a polyline ``trail_px`` pixels wide (default height/100,
    at least 1.5, and with ``detail`` "auto" at most the smallest agent's radius in pixels,
    at least 1, so a small disc is not hidden by its own trail) at height ``trail_z`` [m] (default 5 mm, above the floor and its markers,
    below the agents), in ``trail_colors`` (N, 3 or 4) rgba in 0..1 (default: the
    ``agent_{i}`` geoms' colours). Long trails are subsampled to ``max_trail_segments`` per
    agent, so the scene never overflows ``maxgeom``. (GL lines, not capsules: on a software
    renderer a 64-agent trail of capsules costs more than the rest of the frame.)

    ``plan`` (N, K, 2) [m]: each agent's planned path, drawn whole on every frame as a thin
    pale line of its colour, under the trail, so the distance between plan and motion shows.
    ``endpoints``: a ring in the agent's colour around each ``start_{i}`` marker and a cross
    on each ``goal_{i}``. ``numbers``: each agent's number on it and each ``obstacle_{k}``'s
    number on its top (left out where a disc is under ``frame_marks.MIN_LABEL_PX`` pixels).
    ``fit_arena``: an orthographic camera is widened or narrowed so the floor's walls
    (``wall_*`` geoms; else all static geoms) fill the frame at this aspect ratio.
    ``mocap`` (F, nmocap, 3): mocap body positions per frame (moving obstacles).
    ``detail``: "auto" draws only as finely as the frame can show (cylinder facets, plan and
    trail knots, ring segments chosen from the geoms' sizes in pixels:
    :mod:`pdmsim.render_detail`); "full" keeps the model's quality settings and every knot.
    """
    qpos = _check_qpos(model, qpos_frames)
    if detail not in DETAILS:
        raise InputError(f"render: detail must be one of {', '.join(DETAILS)}, got {detail!r}")
    width, height = _check_size(model, width, height)
    cam_id = _camera_id(model, camera)
    colors = agent_rgba(model, qpos.shape[1] // 2)
    if trails is not None:
        trails = _check_trails(trails, len(qpos))
        n = trails.shape[1]
        colors = agent_rgba(model, n) if trail_colors is None else _check_colors(trail_colors, n)
    if trail_z is None:
        trail_z = TRAIL_Z
    if plan is not None:
        plan = np.asarray(plan, dtype=float)
        if plan.ndim != 3 or plan.shape[2] != 2 or not np.isfinite(plan).all():
            raise InputError(f"render: plan must be finite with shape (N, K, 2), got {plan.shape}")
    for what, per_frame in (("rings", rings), ("labels", labels), ("mocap", mocap)):
        if per_frame is not None and len(per_frame) != len(qpos):
            raise InputError(f"render: {what} must have one entry per frame ({len(qpos)}), "
                             f"got {len(per_frame)}")
    model = _fitted(model, cam_id, width, height, fit_arena)
    gl.require_gl()
    return _frames(model, qpos, cam_id, width, height, trails, colors, trail_px, trail_z,
                   int(max_trail_segments), rings, labels, plan, endpoints, numbers, mocap,
                   detail)


def frame_detail(model: mujoco.MjModel, qpos_frames: np.ndarray, *, camera: str | int = "top",
                 width: int = 320, height: int = 240, fit_arena: bool = False,
                 mocap: np.ndarray | None = None, detail: str = "auto") -> Detail:
    """The :class:`pdmsim.render_detail.Detail` that :func:`iter_frames` draws these frames
    with (the same arguments; it is chosen from the first frame's pose)."""
    qpos = _check_qpos(model, qpos_frames)
    cam_id = _camera_id(model, camera)
    model = _fitted(model, cam_id, width, height, fit_arena)
    data = mujoco.MjData(model)
    return _choose(model, data, qpos[0], None if mocap is None else mocap[0], cam_id, width,
                   height, detail)


def _fitted(model, cam_id: int, width: int, height: int, fit_arena: bool) -> mujoco.MjModel:
    """``model``, or with ``fit_arena`` a copy whose orthographic camera spans the arena."""
    if fit_arena and cam_id >= 0 and _orthographic(model, cam_id):
        model = copy.copy(model)  # the caller's model keeps its camera
        model.cam_fovy[cam_id] = arena_fovy(model, width, height)
    return model


def _choose(model, data, q0, mocap0, cam_id, width, height, detail) -> Detail:
    _pose(model, data, q0, mocap0)
    return choose_detail(model, data, cam_id, width, height, detail)


def _orthographic(model, cam_id: int) -> bool:
    return int(model.cam_projection[cam_id]) == int(mujoco.mjtProjection.mjPROJ_ORTHOGRAPHIC)


def arena_fovy(model: mujoco.MjModel, width: int, height: int) -> float:
    """The vertical extent [m] an orthographic top view needs to show every wall geom
    (``wall_*``; else every static geom but the floor) at a ``width`` x ``height`` frame,
    with ``ARENA_BORDER``; assumes the view is centred on the arena."""
    names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g) or "" for g in range(model.ngeom)]
    body = model.geom_bodyid
    static = [g for g in range(model.ngeom) if model.body_weldid[body[g]] == 0
              and model.body_mocapid[body[g]] < 0 and names[g] != "floor"
              and model.geom_type[g] != mujoco.mjtGeom.mjGEOM_PLANE]
    walls = [g for g in static if names[g].startswith("wall_")] or static
    if not walls:
        return float(model.cam_fovy[0]) if model.ncam else 1.0
    pos = model.geom_pos[walls][:, :2]
    half = np.where(model.geom_type[walls][:, None] == mujoco.mjtGeom.mjGEOM_BOX,
                    model.geom_size[walls][:, :2], model.geom_size[walls][:, :1])
    lo, hi = (pos - half).min(axis=0), (pos + half).max(axis=0)
    w, h = hi - lo
    return float(ARENA_BORDER * max(h, w * height / width))


def _frames(model, qpos, cam_id, width, height, trails, colors, trail_px, trail_z,
            max_segments, rings=None, labels=None, plan=None, endpoints=False, numbers=False,
            mocap=None, detail="auto") -> Iterator[np.ndarray]:
    chosen = _choose(model, mujoco.MjData(model), qpos[0], None if mocap is None else mocap[0],
                     cam_id, width, height, detail)
    model = chosen.apply(model)  # a copy: the endpoint marks may recolour its start markers
    n = len(colors)
    starts, goals = _named_geoms(model, "start_"), _named_geoms(model, "goal_")
    obstacles, agents = _named_geoms(model, "obstacle_"), _agent_geoms(model, n)
    if trail_px is None:
        trail_px = frame_marks.trail_px(model, agents, height, chosen)
    ends = frame_marks.EndpointMarks(model, starts, goals, colors, max(1.5, height / 160),
                                     chosen) if endpoints else None
    data = mujoco.MjData(model)
    try:
        renderer = mujoco.Renderer(model, height=height, width=width)
    except Exception as err:  # the probe passed, but a context for this model did not
        raise gl.RenderUnavailable(
            f"cannot render: creating a {width}x{height} MuJoCo renderer failed "
            f"({type(err).__name__}: {' '.join(str(err).split())[:160]}); {gl.FIX}") from None
    plan_paths = None if plan is None else np.swapaxes(plan, 0, 1)  # (K, N, 2)
    plan_knots = trail_knots = None
    if chosen.line_tol_m > 0:  # simplified once; "full" draws every point
        if plan_paths is not None:
            plan_knots = knots_upto(stream_knots(plan_paths, chosen.line_tol_m), len(plan_paths) - 1)
        if trails is not None:
            trail_knots = stream_knots(trails, chosen.line_tol_m)
    pale = colors.copy()
    pale[:, :3] = colors[:, :3] * (1 - PLAN_WHITE) + PLAN_WHITE
    with renderer:
        for f, q in enumerate(qpos):
            _pose(model, data, q, None if mocap is None else mocap[f])
            renderer.update_scene(data, camera=cam_id)
            scene = renderer.scene
            if rings is not None and len(rings[f]):  # first: they matter most
                frame_marks.add_contact_rings(scene, rings[f], max(2.0, height / 120), chosen)
            if ends is not None:
                ends.add(scene)
            if plan_paths is not None:
                overlay.add_polylines(scene, plan_paths, pale[: plan_paths.shape[1]],
                                      max(1.0, 0.6 * trail_px), PLAN_Z, max_segments, plan_knots)
            if trails is not None:
                _add_trails(scene, trails[: f + 1], colors, trail_px, trail_z, max_segments,
                            None if trail_knots is None else knots_upto(trail_knots, f))
            image = renderer.render()
            texts = frame_marks.numbers(model, data, cam_id, width, height, agents, obstacles) \
                if numbers and cam_id >= 0 else []
            corner = labels[f] if labels is not None else None
            if texts or corner:
                image = overlay.draw_texts(image, texts, corner)
            yield image


def _pose(model, data, q: np.ndarray, mocap_f) -> None:
    """Put the scene in ``data`` at qpos ``q`` (and mocap positions ``mocap_f``)."""
    data.qpos[:] = q
    if mocap_f is not None:
        data.mocap_pos[:] = mocap_f
    # Positions only: geoms, sites, cameras and lights follow qpos; no dynamics needed.
    mujoco.mj_fwdPosition(model, data)


def render_frames(model: mujoco.MjModel, qpos_frames: np.ndarray, *, camera: str | int = "top",
                  width: int = 320, height: int = 240, trails: np.ndarray | None = None,
                  trail_colors: np.ndarray | None = None, trail_px: float | None = None,
                  trail_z: float | None = None,
                  max_trail_segments: int = MAX_TRAIL_SEGMENTS) -> np.ndarray:
    """(F, height, width, 3) uint8: all the frames of :func:`iter_frames` (same arguments)."""
    frames = iter_frames(model, qpos_frames, camera=camera, width=width, height=height,
                         trails=trails, trail_colors=trail_colors, trail_px=trail_px,
                         trail_z=trail_z, max_trail_segments=max_trail_segments)
    out = np.empty((len(qpos_frames), height, width, 3), dtype=np.uint8)
    for k, frame in enumerate(frames):
        out[k] = frame
    return out


def _add_trails(scene: mujoco.MjvScene, path: np.ndarray, colors: np.ndarray, px: float,
                z: float, max_segments: int, knots: np.ndarray | None = None) -> None:
    """Append line segments (``px`` pixels wide) along ``path`` (f+1, N, 2) at height ``z``
    through ``knots`` (f+1, N) bool (default every point) to ``scene``, using at most its
    free geom slots (:func:`pdmsim.overlay.add_polylines`)."""
    overlay.add_polylines(scene, path, colors, px, z, max_segments, knots)


def _check_qpos(model, qpos_frames) -> np.ndarray:
    q = np.asarray(qpos_frames, dtype=float)
    if q.ndim != 2 or q.shape[0] < 1 or q.shape[1] != model.nq:
        raise InputError(f"render: qpos frames must have shape (F >= 1, nq = {model.nq}), "
                         f"got {q.shape}")
    if not np.isfinite(q).all():
        raise InputError(f"render: qpos frame {int(np.flatnonzero(~np.isfinite(q).all(1))[0])} "
                         "is not finite")
    return q


def _check_size(model, width, height) -> tuple[int, int]:
    if int(width) != width or int(height) != height or width < 1 or height < 1:
        raise InputError(f"render: width and height must be positive integers, got "
                         f"{width}x{height}")
    buf_w, buf_h = model.vis.global_.offwidth, model.vis.global_.offheight
    if width > buf_w or height > buf_h:
        raise InputError(f"render: {width}x{height} is larger than the model's off-screen "
                         f"framebuffer {buf_w}x{buf_h}; set <visual><global offwidth=... "
                         "offheight=.../></visual> in the MJCF, or render smaller")
    return int(width), int(height)


def _camera_id(model, camera) -> int:
    """Camera id of a name or an index (-1: MuJoCo's free camera)."""
    if isinstance(camera, str):
        cid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
        ok = cid >= 0
    else:
        cid = int(camera)
        ok = -1 <= cid < model.ncam
    if not ok:
        names = ", ".join(model.camera(k).name for k in range(model.ncam)) or "none"
        raise InputError(f"render: camera {camera!r} is not in the model (cameras: {names})")
    return cid


def _check_trails(trails, n_frames) -> np.ndarray:
    t = np.asarray(trails, dtype=float)
    if t.ndim != 3 or t.shape[0] != n_frames or t.shape[2] != 2 or t.shape[1] < 1:
        raise InputError(f"render: trails must have shape (F = {n_frames}, N, 2), got {t.shape}")
    if not np.isfinite(t).all():
        raise InputError("render: trails contain non-finite positions")
    return t


def _check_colors(colors, n) -> np.ndarray:
    c = np.asarray(colors, dtype=float)
    if c.ndim != 2 or c.shape[0] != n or c.shape[1] not in (3, 4):
        raise InputError(f"render: trail_colors must have shape ({n}, 3 or 4), got {c.shape}")
    if c.shape[1] == 3:
        c = np.concatenate([c, np.ones((n, 1))], axis=1)
    return np.clip(c, 0.0, 1.0)
