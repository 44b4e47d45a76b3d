"""Executions to videos: the frames of a simulated run, on the plan's clock from t = 0.

:func:`render_execution` writes a real-time video of an ``Execution`` of a ``World``;
:func:`execution_frames` yields its frames (what they show: its docstring);
:func:`contact_rings` places the red rings; :func:`bench_render` times a frame.
The drawing itself is :func:`pdmsim.render.iter_frames`.
"""
from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Iterator

import mujoco
import numpy as np

from .errors import InputError
from .render import _agent_geoms, iter_frames
from .video import write_video

CONTACT_HOLD_S = 0.3     # s: a contact's ring stays this long after the pair separates, so a
                         # touch of one step is still seen at 25 frames a second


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
                     show_contacts: bool = True, plan: np.ndarray | None = None,
                     detail: str = "auto") -> Path:
    """Render ``execution`` (its ``frames_qpos`` (F, nq), ``frame_times`` (F,) and
    ``frame_xy`` (F, N, 2)) of ``world`` (its compiled ``model``) to a video at ``path``.

    What the frames show: :func:`execution_frames`. ``fps`` defaults to real time: one
    over the recorded frame interval of simulated time. Frames stream into the encoder, so
    long runs do not have to fit in memory.
    """
    frames = execution_frames(world, execution, camera=camera, width=width, height=height,
                              trails=trails, show_time=show_time, show_contacts=show_contacts,
                              plan=plan, detail=detail)
    if fps is None:
        fps = execution_fps(execution.frame_times)
    return write_video(frames, path, fps)


def execution_frames(world, execution, *, camera: str = "top", width: int = 320, height: int = 240,
                     trails: bool = True, show_time: bool = True,
                     show_contacts: bool = True, plan: np.ndarray | None = None,
                     detail: str = "auto") -> Iterator[np.ndarray]:
    """The RGB frames (H, W, 3) uint8 of ``render_execution``.

    The recorded frames are resampled (linear in time, at the recorded interval) onto a
    clock that starts at t = 0, the plan's start (the tracker's reference may begin to move
    a fraction of a step earlier; those instants are left out). Every frame shows the whole
    arena with its walls (the top camera is fitted to the frame's aspect), each start as a
    ring and each goal as a cross in the agent's colour, agent and obstacle numbers (the
    indices ``check`` and ``simulate`` print), the trail of each agent's motion so far and,
    with ``plan`` (N, H, 2) [m], its planned path as a pale line; ``show_time`` writes the
    plan's clock (and "contact" while one is shown); ``show_contacts`` draws a red ring in a
    dark casing where each contact event of ``execution.pairs`` happens, from its start
    until ``CONTACT_HOLD_S`` after its end. ``detail``: as in :func:`pdmsim.render.iter_frames`
    ("auto": only as fine as the frame shows).
    """
    model = _world_model(world)
    if getattr(execution, "frames_qpos", None) is None:
        raise InputError("render: the execution recorded no frames; simulate it with "
                         "record_every=k to render it")
    times, qpos, xy = resample_from_zero(np.asarray(execution.frame_times, dtype=float),
                                         np.asarray(execution.frames_qpos, dtype=float),
                                         np.asarray(execution.frame_xy, dtype=float))
    mocap = mover_mocap(model, getattr(world, "scenario", None), times)
    rings = contact_rings(model, execution, times=times, xy=xy, mocap=mocap) if show_contacts else None
    labels = None
    if show_time:
        labels = [f"t = {t:5.2f} s" + ("   contact" if rings is not None and len(rings[f]) else "")
                  for f, t in enumerate(times)]

    return iter_frames(model, qpos, camera=camera, width=width, height=height,
                       trails=xy if trails else None, rings=rings, labels=labels, plan=plan,
                       endpoints=True, numbers=True, fit_arena=True, mocap=mocap, detail=detail)


def mover_mocap(model: mujoco.MjModel, scn, times: np.ndarray) -> np.ndarray | None:
    """(F, nmocap, 3) mocap body positions at ``times`` (F,) [s]: each moving cylinder of
    ``scn`` (``mover_ids``, ``mover_centers``) drives the mocap body of its geom
    ``obstacle_{k}``; other mocap bodies stay where the model puts them. None when the
    model has no mocap body or ``scn`` no mover."""
    if model.nmocap == 0 or scn is None or not getattr(scn, "n_movers", 0):
        return None
    out = np.zeros((len(times), model.nmocap, 3))
    for b in range(model.nbody):
        if model.body_mocapid[b] >= 0:
            out[:, model.body_mocapid[b]] = model.body_pos[b]
    centres = scn.mover_centers(times)  # (F, Mm, 2)
    for m, k in enumerate(scn.mover_ids):
        gid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, f"obstacle_{int(k)}")
        mid = model.body_mocapid[model.geom_bodyid[gid]] if gid >= 0 else -1
        if mid >= 0:
            out[:, mid, :2] = centres[:, m] - model.geom_pos[gid][:2]
    return out


def resample_from_zero(times: np.ndarray, qpos: np.ndarray, xy: np.ndarray):
    """(times (F',), qpos (F', nq), xy (F', N, 2)) on the grid 0, d, 2d, ... up to the last
    recorded time, d the recorded interval, linear in time between recorded frames. Frames
    that already start at or after 0 are returned as they are."""
    if len(times) < 2 or times[0] >= -1e-12:
        return times, qpos, xy
    d = float(np.median(np.diff(times)))
    grid = np.arange(0.0, times[-1] + 1e-9, d)
    if len(grid) == 0:
        return times[-1:], qpos[-1:], xy[-1:]
    k = np.clip(np.searchsorted(times, grid, side="right") - 1, 0, len(times) - 2)
    w = np.clip((grid - times[k]) / (times[k + 1] - times[k]), 0.0, 1.0)
    q = qpos[k] + w[:, None] * (qpos[k + 1] - qpos[k])
    p = xy[k] + w[:, None, None] * (xy[k + 1] - xy[k])
    return grid, q, p


def contact_rings(model: mujoco.MjModel, execution, *, times: np.ndarray | None = None,
                  xy: np.ndarray | None = None, mocap: np.ndarray | None = None) -> list[np.ndarray]:
    """Per frame, a (K, 4) array (x, y, radius, z) [m] of rings marking the contacts then.

    Each event of ``execution.pairs`` (``geoms`` [agent, other], ``start_s``, ``end_s``) is
    marked from ``start_s`` to ``end_s + CONTACT_HOLD_S`` at the point of contact: on the
    agent's rim towards the other agent or obstacle (from the frame's simulated positions),
    or around the agent for a wall. The ring's radius is 1.2 x the agent's; it is drawn just
    above the agents' tops. ``times`` (F,) and ``xy`` (F, N, 2) replace the execution's
    ``frame_times`` and ``frame_xy`` (resampled frames). An obstacle's point is its centre
    for a cylinder, the nearest point of its rectangle for a box, and for a geom on a mocap
    body (a moving cylinder) its centre at the frame (``mocap`` (F, nmocap, 3)).
    """
    times = np.asarray(execution.frame_times if times is None else times, dtype=float)
    xy = np.asarray(execution.frame_xy if xy is None else xy, dtype=float)  # (F, N, 2)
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
                toward = _obstacle_point(model, gid, p, None if mocap is None else mocap[f])
            else:
                toward = None
            if toward is not None:
                d = toward - p
                norm = float(np.linalg.norm(d))
                p = p + (r * d / norm if norm > 1e-12 else 0.0)
            out[f].append((p[0], p[1], 1.2 * r, top))
    return [np.array(v, dtype=float).reshape(-1, 4) for v in out]


def _obstacle_point(model: mujoco.MjModel, gid: int, p: np.ndarray, mocap_f) -> np.ndarray:
    """(2,) the point of obstacle geom ``gid`` an agent at ``p`` (2,) is in contact with (the
    module's rule, ``contact_rings``), its mocap body at ``mocap_f`` (nmocap, 3) if it has one."""
    body = model.geom_bodyid[gid]
    mid = model.body_mocapid[body]
    if mid >= 0 and mocap_f is not None:
        centre = mocap_f[mid, :2] + model.geom_pos[gid][:2]
    elif body == 0:
        centre = model.geom_pos[gid][:2]
    else:
        centre = model.body_pos[body][:2] + model.geom_pos[gid][:2]
    if model.geom_type[gid] != mujoco.mjtGeom.mjGEOM_BOX:
        return np.asarray(centre, dtype=float)
    mat = np.zeros(9)
    mujoco.mju_quat2Mat(mat, model.geom_quat[gid])
    rot = mat.reshape(3, 3)[:2, :2]  # columns: the box's x and y axes in the plane
    half = model.geom_size[gid][:2]
    q = np.clip((np.asarray(p) - centre) @ rot, -half, half)
    return centre + rot @ q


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
                 height: int = 240, camera: str = "top", seed: int = 0,
                 overlays: bool = False, detail: str = "auto") -> float:
    """Milliseconds per rendered frame (trails on) for a world of ``n_agents`` crossing agents.

    Builds the scenario's world with :func:`pdmsim.world.build_world` and renders ``n_frames``
    states interpolated from start to goal; the first frame (GL context set-up) is not timed.
    ``overlays``: also what a video adds (the plan, start rings, goal crosses, numbers, the
    clock, the fitted top view). ``detail``: as in :func:`pdmsim.render.iter_frames`.
    """
    from .world import build_world

    scn = _bench_scenario(n_agents, seed)
    world = build_world(scn)
    model = _world_model(world)
    s = np.linspace(0.0, 1.0, n_frames + 1)[:, None, None]
    xy = scn.starts[None] * (1 - s) + scn.goals[None] * s  # (F, N, 2)
    qpos = _bench_qpos(world, model, xy)

    extra = {}
    if overlays:
        extra = dict(plan=np.swapaxes(xy, 0, 1), endpoints=True, numbers=True, fit_arena=True,
                     labels=[f"t = {0.1 * k:5.2f} s" for k in range(len(qpos))])
    frames = iter_frames(model, qpos, camera=camera, width=width, height=height, trails=xy,
                         detail=detail, **extra)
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
