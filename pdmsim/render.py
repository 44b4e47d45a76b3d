"""Off-screen rendering of recorded MuJoCo states to frames, and frames to mp4 / gif.

- :func:`iter_frames` / :func:`render_frames`: qpos frames (F, nq) -> RGB images
  (F, height, width, 3) uint8 from a named camera, with optional agent trails drawn as extra
  scene geoms (lines through the recorded xy positions).
- :func:`write_video`: frames -> ``.mp4`` (libx264, yuv420p) or ``.gif``, chosen by the
  suffix, written atomically.
- :func:`render_execution`: an ``Execution`` of a ``World`` -> a real-time video file.
- :func:`bench_render`: milliseconds per frame, for ``scripts/``.

The GL backend is chosen by :mod:`pdmsim.gl` before mujoco is imported.
"""
from __future__ import annotations

from . import gl  # first: it sets MUJOCO_GL before mujoco is imported

import math
import time
from pathlib import Path
from typing import Iterable, Iterator

import mujoco
import numpy as np

from .errors import InputError
from .fileio import atomic_path

VIDEO_SUFFIXES = (".mp4", ".gif")
MP4_QUALITY = 7          # imageio-ffmpeg's 0..10 scale; 7 -> x264 crf 15: sharp lines, small files
MAX_TRAIL_SEGMENTS = 64  # per agent and frame: trails stay cheap and far under scene.maxgeom
TRAIL_Z = 0.005          # m: above the floor markers (~1.5 mm), below agent tops
RING_SEGMENTS = 24       # line segments per contact ring
RING_RGBA = np.array([1.0, 0.05, 0.05, 1.0], dtype=np.float32)
CONTACT_HOLD_S = 0.3     # s: a contact's ring stays this long after the pair separates, so a
                         # touch of one step is still seen at 25 frames a second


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
    """Geom id of agent i: the geom named ``agent_{i}``, else body ``agent_{i}``'s first geom,
    else -1."""
    out = []
    for i in range(n_agents):
        gid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, f"agent_{i}")
        if gid < 0:
            bid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, f"agent_{i}")
            ids = np.flatnonzero(model.geom_bodyid == bid) if bid >= 0 else []
            gid = int(ids[0]) if len(ids) else -1
        out.append(int(gid))
    return out


def iter_frames(model: mujoco.MjModel, qpos_frames: np.ndarray, *, camera: str | int = "top",
                width: int = 320, height: int = 240, trails: np.ndarray | None = None,
                trail_colors: np.ndarray | None = None, trail_px: float | None = None,
                trail_z: float | None = None,
                max_trail_segments: int = MAX_TRAIL_SEGMENTS, rings: list | None = None,
                labels: list | None = None) -> Iterator[np.ndarray]:
    """Yield one (height, width, 3) uint8 RGB image per row of ``qpos_frames`` (F, nq).

    ``rings``: per frame, a (K, 4) array of red rings to draw (x, y, radius, z) [m], e.g.
    where contacts happen; ``labels``: per frame, a text drawn in the top-left corner
    (e.g. the time).

    ``trails`` (F, N, 2) are the agents' xy positions [m] at the frames; frame f draws each
    agent's path over frames 0..f as a polyline ``trail_px`` pixels wide (default height/100,
    at least 1.5) at height ``trail_z`` [m] (default 5 mm, above the floor and its markers,
    below the agents), in ``trail_colors`` (N, 3 or 4) rgba in 0..1 (default: the
    ``agent_{i}`` geoms' colours). Long trails are subsampled to ``max_trail_segments`` per
    agent, so the scene never overflows ``maxgeom``. (GL lines, not capsules: on a software
    renderer a 64-agent trail of capsules costs more than the rest of the frame.)
    """
    qpos = _check_qpos(model, qpos_frames)
    width, height = _check_size(model, width, height)
    cam_id = _camera_id(model, camera)
    colors = None
    if trails is not None:
        trails = _check_trails(trails, len(qpos))
        n = trails.shape[1]
        colors = agent_rgba(model, n) if trail_colors is None else _check_colors(trail_colors, n)
        if trail_px is None:
            trail_px = max(1.5, height / 100)
        if trail_z is None:
            trail_z = TRAIL_Z
    for what, per_frame in (("rings", rings), ("labels", labels)):
        if per_frame is not None and len(per_frame) != len(qpos):
            raise InputError(f"render: {what} must have one entry per frame ({len(qpos)}), "
                             f"got {len(per_frame)}")
    gl.require_gl()
    return _frames(model, qpos, cam_id, width, height, trails, colors, trail_px, trail_z,
                   int(max_trail_segments), rings, labels)


def _frames(model, qpos, cam_id, width, height, trails, colors, trail_px, trail_z,
            max_segments, rings=None, labels=None) -> Iterator[np.ndarray]:
    data = mujoco.MjData(model)
    try:
        renderer = mujoco.Renderer(model, height=height, width=width)
    except Exception as err:  # the probe passed, but a context for this model did not
        raise gl.RenderUnavailable(
            f"cannot render: creating a {width}x{height} MuJoCo renderer failed "
            f"({type(err).__name__}: {' '.join(str(err).split())[:160]}); {gl.FIX}") from None
    with renderer:
        for f, q in enumerate(qpos):
            data.qpos[:] = q
            # Positions only: geoms, sites, cameras and lights follow qpos; no dynamics needed.
            mujoco.mj_fwdPosition(model, data)
            renderer.update_scene(data, camera=cam_id)
            if trails is not None:
                _add_trails(renderer.scene, trails[: f + 1], colors, trail_px, trail_z,
                            max_segments)
            if rings is not None and len(rings[f]):
                _add_rings(renderer.scene, np.asarray(rings[f], dtype=float),
                           max(2.0, height / 120))
            image = renderer.render()
            if labels is not None and labels[f]:
                image = _label(image, labels[f])
            yield image


def _add_rings(scene: mujoco.MjvScene, rings: np.ndarray, px: float) -> None:
    """Append a red polyline circle (``px`` pixels wide) per row (x, y, radius, z) of ``rings``,
    as far as the scene's free geom slots allow."""
    ang = np.linspace(0.0, 2 * np.pi, RING_SEGMENTS + 1)
    unit = np.stack([np.cos(ang), np.sin(ang)], axis=1)
    identity, size = np.eye(3).ravel(), np.zeros(3)
    for x, y, r, z in rings:
        if scene.maxgeom - scene.ngeom < RING_SEGMENTS:
            return
        pts = np.concatenate([np.array([x, y]) + r * unit, np.full((len(unit), 1), z)], axis=1)
        for a, b in zip(pts[:-1], pts[1:]):
            geom = scene.geoms[scene.ngeom]
            mujoco.mjv_initGeom(geom, mujoco.mjtGeom.mjGEOM_LINE, size, a, identity, RING_RGBA)
            mujoco.mjv_connector(geom, mujoco.mjtGeom.mjGEOM_LINE, px, a, b)
            scene.ngeom += 1


def _label(image: np.ndarray, text: str) -> np.ndarray:
    """``image`` (H, W, 3) uint8 with ``text`` in white on a dark box in its top-left corner."""
    from PIL import Image, ImageDraw, ImageFont

    h = image.shape[0]
    size = max(10, h // 22)
    try:
        font = ImageFont.load_default(size=size)
    except (TypeError, OSError):  # a Pillow without FreeType: its fixed bitmap font
        font = ImageFont.load_default()
    pil = Image.fromarray(image)
    draw = ImageDraw.Draw(pil)
    pad = max(2, size // 4)
    box = draw.textbbox((pad, pad), text, font=font)
    draw.rectangle((0, 0, box[2] + pad, box[3] + pad), fill=(20, 20, 20))
    draw.text((pad, pad), text, fill=(255, 255, 255), font=font)
    return np.asarray(pil)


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
                z: float, max_segments: int) -> None:
    """Append line segments (``px`` pixels wide) along ``path`` (f+1, N, 2) at height ``z``
    to ``scene``, using at most its free geom slots."""
    n_points, n_agents = path.shape[:2]
    if n_points < 2:
        return
    per_agent = min(max_segments, (scene.maxgeom - scene.ngeom) // n_agents)
    if per_agent < 1:
        return
    # Evenly spread knots, always through the first and the newest point.
    knots = np.unique(np.round(np.linspace(0, n_points - 1, min(n_points, per_agent + 1))))
    pts = np.concatenate([path[knots.astype(int)],
                          np.full((len(knots), n_agents, 1), z)], axis=2)  # (K, N, 3)
    seg_from, seg_to = pts[:-1], pts[1:]
    moving = np.linalg.norm(seg_to - seg_from, axis=2) > 1e-9  # (K-1, N)
    identity = np.eye(3).ravel()
    size = np.zeros(3)
    for i in range(n_agents):
        rgba = colors[i].astype(np.float32)
        for k in np.flatnonzero(moving[:, i]):
            geom = scene.geoms[scene.ngeom]
            mujoco.mjv_initGeom(geom, mujoco.mjtGeom.mjGEOM_LINE, size, seg_from[k, i],
                                identity, rgba)
            mujoco.mjv_connector(geom, mujoco.mjtGeom.mjGEOM_LINE, px, seg_from[k, i],
                                 seg_to[k, i])
            scene.ngeom += 1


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


# --------------------------------------------------------------------------------------------
# Video files

def write_video(frames: np.ndarray | Iterable[np.ndarray], path: str | Path, fps: float) -> Path:
    """Write RGB frames ((F, H, W, 3) uint8, or an iterable of (H, W, 3)) to ``path``.

    The suffix picks the format: ``.mp4`` (H.264, yuv420p, playable everywhere; an odd width
    or height is padded by one replicated pixel, since yuv420p needs even sizes) or ``.gif``
    (looping; GIF stores delays in 1/100 s, and identical consecutive frames may be merged
    into one longer frame). ``fps`` is frames per second of playback. Written atomically:
    on any error no file (or the old one) is left at ``path``. Returns ``path``.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in VIDEO_SUFFIXES:
        raise InputError(f"{path}: unsupported video format {path.suffix or '(no suffix)'!r}; "
                         "use .mp4 or .gif")
    fps = float(fps)
    if not math.isfinite(fps) or fps <= 0:
        raise InputError(f"{path}: fps must be a positive number, got {fps}")
    frames = iter(frames)
    first = next(frames, None)
    if first is None:
        raise InputError(f"{path}: no frames to write")
    shape = _check_frame(first, None, path, 0)
    try:
        with atomic_path(path) as tmp:
            writer = _write_mp4 if suffix == ".mp4" else _write_gif
            n = writer(tmp, _checked(first, frames, shape, path), shape, fps)
    except OSError as err:
        raise InputError(f"{path}: cannot write video: {err.strerror or err}") from None
    if n < 1:
        raise InputError(f"{path}: no frames written")
    return path


def _checked(first, rest, shape, path) -> Iterator[np.ndarray]:
    yield first
    for k, frame in enumerate(rest, start=1):
        _check_frame(frame, shape, path, k)
        yield frame


def _check_frame(frame, shape, path, k) -> tuple:
    if not isinstance(frame, np.ndarray) or frame.dtype != np.uint8 or frame.ndim != 3 \
            or frame.shape[2] != 3 or (shape is not None and frame.shape != shape):
        want = f"{shape}" if shape is not None else "(H, W, 3)"
        got = getattr(frame, "shape", type(frame).__name__)
        raise InputError(f"{path}: frame {k} must be a uint8 array of shape {want}, got {got} "
                         f"{getattr(frame, 'dtype', '')}".rstrip())
    return frame.shape


def _write_mp4(tmp: Path, frames: Iterator[np.ndarray], shape: tuple, fps: float) -> int:
    import imageio_ffmpeg

    h, w = shape[0] + shape[0] % 2, shape[1] + shape[1] % 2
    pad = ((0, h - shape[0]), (0, w - shape[1]), (0, 0))
    writer = imageio_ffmpeg.write_frames(str(tmp), (w, h), fps=fps, codec="libx264",
                                         pix_fmt_out="yuv420p", quality=MP4_QUALITY,
                                         macro_block_size=1, ffmpeg_log_level="error",
                                         output_params=["-movflags", "+faststart"])
    writer.send(None)
    n = 0
    try:
        for frame in frames:
            writer.send(np.ascontiguousarray(np.pad(frame, pad, mode="edge")))
            n += 1
    finally:
        writer.close()
    return n


def _write_gif(tmp: Path, frames: Iterator[np.ndarray], shape: tuple, fps: float) -> int:
    import imageio.v3 as iio

    stack = np.stack(list(frames))  # Pillow assembles a GIF in memory anyway
    iio.imwrite(tmp, stack, extension=".gif", plugin="pillow", duration=1000.0 / fps, loop=0)
    return len(stack)


# --------------------------------------------------------------------------------------------
# Executions

def execution_fps(frame_times: np.ndarray) -> float:
    """Playback rate [frames/s] that shows ``frame_times`` (F,) [s of sim time] in real time."""
    t = np.asarray(frame_times, dtype=float)
    if len(t) < 2:
        return 25.0  # a single frame: any rate shows it "in real time"
    dt = float(np.median(np.diff(t)))
    if not math.isfinite(dt) or dt <= 0:
        raise InputError(f"render: frame times must increase, got median step {dt}")
    return 1.0 / dt


def render_execution(world, execution, path: str | Path, *, camera: str = "top",
                     width: int = 320, height: int = 240, fps: float | None = None,
                     trails: bool = True, show_time: bool = True,
                     show_contacts: bool = True) -> Path:
    """Render ``execution`` (its ``frames_qpos`` (F, nq), ``frame_times`` (F,) and
    ``frame_xy`` (F, N, 2)) of ``world`` (its compiled ``model``) to a video at ``path``.

    ``fps`` defaults to real time: one over the recorded frame interval of simulated time.
    ``show_time`` writes the plan's clock on every frame (and "contact" while one is
    shown); ``show_contacts`` draws a red ring where each contact event of
    ``execution.pairs`` happens, from its start until ``CONTACT_HOLD_S`` after its end.
    Frames stream into the encoder, so long runs do not have to fit in memory.
    """
    frames = execution_frames(world, execution, camera=camera, width=width, height=height,
                              trails=trails, show_time=show_time, show_contacts=show_contacts)
    if fps is None:
        fps = execution_fps(execution.frame_times)
    return write_video(frames, path, fps)


def execution_frames(world, execution, *, camera: str = "top", width: int = 320, height: int = 240,
                     trails: bool = True, show_time: bool = True,
                     show_contacts: bool = True) -> Iterator[np.ndarray]:
    """The RGB frames (H, W, 3) uint8 of ``render_execution``, one per recorded frame."""
    model = _world_model(world)
    if getattr(execution, "frames_qpos", None) is None:
        raise InputError("render: the execution recorded no frames; simulate it with "
                         "record_every=k to render it")
    rings = contact_rings(model, execution) if show_contacts else None
    labels = None
    if show_time:
        labels = [f"t = {t:6.2f} s" + ("   contact" if rings is not None and len(rings[f]) else "")
                  for f, t in enumerate(execution.frame_times)]
    return iter_frames(model, execution.frames_qpos, camera=camera, width=width,
                       height=height, trails=execution.frame_xy if trails else None,
                       rings=rings, labels=labels)


def contact_rings(model: mujoco.MjModel, execution) -> list[np.ndarray]:
    """Per frame, a (K, 4) array (x, y, radius, z) [m] of rings marking the contacts then.

    Each event of ``execution.pairs`` (``geoms`` [agent, other], ``start_s``, ``end_s``) is
    marked from ``start_s`` to ``end_s + CONTACT_HOLD_S`` at the point of contact: on the
    agent's rim towards the other agent or obstacle (from the frame's simulated positions),
    or around the agent for a wall. The ring's radius is the agent's; it is drawn just above
    the agents' tops.
    """
    times = np.asarray(execution.frame_times, dtype=float)
    xy = np.asarray(execution.frame_xy, dtype=float)  # (F, N, 2)
    out = [[] for _ in times]
    n = xy.shape[1]
    agents = _agent_geoms(model, n)
    top = max((model.body_pos[model.geom_bodyid[g]][2] + model.geom_size[g][1] for g in agents
               if g >= 0), default=0.0) + 0.002
    for event in getattr(execution, "pairs", None) or []:
        names = event.get("geoms", [])
        i = _agent_index(names[0]) if names else None
        if i is None or i >= n:
            continue
        r = float(model.geom_size[agents[i]][0]) if agents[i] >= 0 else 0.02
        shown = np.flatnonzero((times >= event["start_s"] - 1e-9)
                               & (times <= event["end_s"] + CONTACT_HOLD_S))
        other = names[1] if len(names) > 1 else ""
        j = _agent_index(other)
        gid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, other) if other else -1
        for f in shown:
            p = xy[f, i]
            if j is not None and j < n:
                toward = xy[f, j]
            elif other.startswith("obstacle_") and gid >= 0:
                toward = model.geom_pos[gid][:2]
            else:
                toward = None
            if toward is not None:
                d = toward - p
                norm = float(np.linalg.norm(d))
                p = p + (r * d / norm if norm > 1e-12 else 0.0)
            out[f].append((p[0], p[1], 1.2 * r, top))
    return [np.array(v, dtype=float).reshape(-1, 4) for v in out]


def _agent_index(name: str) -> int | None:
    """i of a geom named ``agent_{i}``, else None."""
    if name.startswith("agent_") and name[6:].isdigit():
        return int(name[6:])
    return None


def _world_model(world) -> mujoco.MjModel:
    if isinstance(world, mujoco.MjModel):
        return world
    for attr in ("model", "mj_model"):
        model = getattr(world, attr, None)
        if isinstance(model, mujoco.MjModel):
            return model
    physics = getattr(world, "physics", None)  # a dm_control Physics wraps the raw model
    if physics is not None:
        return physics.model.ptr
    raise TypeError(f"render: cannot find a mujoco.MjModel on {type(world).__name__}")


# --------------------------------------------------------------------------------------------
# Benchmark

def bench_render(n_agents: int = 8, *, n_frames: int = 20, width: int = 320,
                 height: int = 240, camera: str = "top", seed: int = 0) -> float:
    """Milliseconds per rendered frame (trails on) for a world of ``n_agents`` crossing agents.

    Builds the scenario's world with :func:`pdmsim.world.build_world` and renders ``n_frames``
    states interpolated from start to goal; the first frame (GL context set-up) is not timed.
    """
    from .world import build_world

    scn = _bench_scenario(n_agents, seed)
    world = build_world(scn)
    model = _world_model(world)
    s = np.linspace(0.0, 1.0, n_frames + 1)[:, None, None]
    xy = scn.starts[None] * (1 - s) + scn.goals[None] * s  # (F, N, 2)
    qpos = _bench_qpos(world, model, xy)
    frames = iter_frames(model, qpos, camera=camera, width=width, height=height, trails=xy)
    next(frames)
    t0 = time.perf_counter()
    count = sum(1 for _ in frames)
    return 1000.0 * (time.perf_counter() - t0) / count


def _bench_scenario(n_agents: int, seed: int):
    """``n_agents`` discs on a circle, each crossing to the antipode, with two obstacles."""
    from .scenario import Scenario

    rng = np.random.default_rng(seed)
    phase = rng.uniform(0, 2 * np.pi)
    ang = phase + 2 * np.pi * np.arange(n_agents) / n_agents
    ring = 0.5 + 0.4 * np.stack([np.cos(ang), np.sin(ang)], axis=1)
    radius = min(0.025, 0.4 * np.pi * 0.4 / max(n_agents, 1))  # neighbours on the ring never touch
    return Scenario(name=f"bench-{n_agents}", family="bench",
                    workspace=np.array([[0.0, 0.0], [1.0, 1.0]]), horizon=64, dt=0.1,
                    starts=ring, goals=1.0 - ring, radii=np.full(n_agents, radius),
                    vmax=np.full(n_agents, 0.5),
                    obstacle_centers=np.array([[0.1, 0.1], [0.9, 0.9]]),
                    obstacle_radii=np.array([0.04, 0.04])).validate("bench")


def _bench_qpos(world, model, xy: np.ndarray) -> np.ndarray:
    """(F, nq) qpos placing the agents at ``xy`` (F, N, 2) via the world's slide joints."""
    qpos = np.zeros((len(xy), model.nq))
    qpos[:, world.qadr] = xy
    return qpos
