"""Seconds a video frame costs, as ``simulate --video`` draws it, at the model's full detail
and at the detail chosen for the frame (``pdmsim.render_detail``), in one run.

    python scripts/bench_render.py [--suite SCALE256] [--instance 0] [--size 320x240]
                                   [--frames 20] [--source run|plan] [--json FILE]

The scene: instance ``--instance`` of ``--suite`` (a name in assets/suites/ or a file) and
its straight-line plan. ``--source run`` (the default) executes that plan in MuJoCo,
recording frames at the video rate, and renders the run with everything a video shows:
the plan, trails, start rings, goal crosses, contact rings (the straight line collides),
numbers and the clock; ``plan`` renders the plan itself at the video rate, no simulation
and so no contact rings. ``--frames`` frames are timed for each detail, spread over the
whole run (every k-th recorded frame), after one untimed frame each (GL set-up). The two
details render alternately, frame by frame, so a loaded machine slows both alike; the
script prints wall and CPU seconds a frame (CPU: this process, Mesa's threads included),
the ratios full / auto, and how far the two sets of frames differ in pixels.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
import types
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pdmsim import render  # noqa: E402  (first: it picks the GL backend)
from pdmsim.bench.suites import load_suite  # noqa: E402
from pdmsim.pipeline import VIDEO_FPS  # noqa: E402
from pdmsim.playback import execution_frames, mover_mocap, resample_from_zero  # noqa: E402
from pdmsim.world import build_world  # noqa: E402

DETAILS = ("full", "auto")


def _execution(scn, world, plan, source: str):
    """An execution-like record (frame_times, frames_qpos, frame_xy, pairs) of ``plan``."""
    every = max(1, int(round(1.0 / (VIDEO_FPS * world.model.opt.timestep))))
    if source == "run":
        from pdmsim.execute import simulate

        t = time.perf_counter()
        ex = simulate(scn, plan, world=world, record_every=every)
        print(f"simulated {ex.sim_time_s:.2f} s in {time.perf_counter() - t:.1f} s wall, "
              f"{ex.contacts} contact events, {len(ex.frame_times)} frames", flush=True)
        return ex
    times = np.arange(0.0, (scn.horizon - 1) * scn.dt + 1e-9, 1.0 / VIDEO_FPS)
    k = times / scn.dt
    lo = np.minimum(np.floor(k).astype(int), scn.horizon - 2)
    w = (k - lo)[None, :, None]
    xy = np.swapaxes(plan[:, lo] * (1 - w) + plan[:, lo + 1] * w, 0, 1)  # (F, N, 2)
    qpos = np.zeros((len(times), world.model.nq))
    qpos[:, world.qadr] = xy
    return types.SimpleNamespace(frame_times=times, frames_qpos=qpos, frame_xy=xy, pairs=[])


def _strided(ex, frames: int):
    """The execution's frames 0, k, 2k, ... (1 + ``frames`` of them, spanning the run)."""
    k = max(1, (len(ex.frame_times) - 1) // max(frames, 1))
    return types.SimpleNamespace(frame_times=np.asarray(ex.frame_times)[::k],
                                 frames_qpos=np.asarray(ex.frames_qpos)[::k],
                                 frame_xy=np.asarray(ex.frame_xy)[::k],
                                 pairs=getattr(ex, "pairs", []))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--suite", default="SCALE256")
    ap.add_argument("--instance", type=int, default=0)
    ap.add_argument("--size", default="320x240")
    ap.add_argument("--frames", type=int, default=20)
    ap.add_argument("--source", choices=("run", "plan"), default="run")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args(argv)
    width, height = (int(v) for v in args.size.lower().split("x"))

    scn = load_suite(args.suite).scenarios[args.instance]
    world = build_world(scn)
    plan = scn.straight_line()
    print(f"{scn.name}: {scn.n_agents} robots, {len(scn.obstacle_radii)} cylinders, "
          f"{width}x{height}, source {args.source}", flush=True)
    ex = _strided(_execution(scn, world, plan, args.source), args.frames)

    gens = {d: execution_frames(world, ex, width=width, height=height, plan=plan, detail=d)
            for d in DETAILS}
    last = {d: next(gens[d]) for d in DETAILS}  # GL set-up, untimed
    wall = {d: 0.0 for d in DETAILS}
    cpu = {d: 0.0 for d in DETAILS}
    diff, differ, count = 0.0, 0.0, 0
    for _ in range(len(ex.frame_times) - 1):
        for d in DETAILS:
            t, c = time.perf_counter(), time.process_time()
            last[d] = next(gens[d], None)
            wall[d] += time.perf_counter() - t
            cpu[d] += time.process_time() - c
        if last["full"] is None or last["auto"] is None:
            break
        count += 1
        delta = np.abs(last["full"].astype(int) - last["auto"].astype(int))
        diff += float(delta.mean())
        differ += float((delta.max(axis=2) > 8).mean())
    for g in gens.values():
        g.close()

    times, qpos, _ = resample_from_zero(np.asarray(ex.frame_times), np.asarray(ex.frames_qpos),
                                        np.asarray(ex.frame_xy))
    chosen = render.frame_detail(world.model, qpos, width=width, height=height, fit_arena=True,
                                 mocap=mover_mocap(world.model, scn, times))
    rows = {d: {"wall_s_per_frame": wall[d] / count, "cpu_s_per_frame": cpu[d] / count}
            for d in DETAILS}
    print(f"\n{count} frames each; auto chose {chosen}")
    print(f"{'detail':8s} {'wall s/frame':>13s} {'CPU s/frame':>12s}")
    for d in DETAILS:
        print(f"{d:8s} {rows[d]['wall_s_per_frame']:13.3f} {rows[d]['cpu_s_per_frame']:12.3f}")
    ratio_wall = wall["full"] / wall["auto"]
    ratio_cpu = cpu["full"] / cpu["auto"]
    print(f"full / auto: {ratio_wall:.2f}x wall, {ratio_cpu:.2f}x CPU; frames differ by "
          f"{diff / count:.2f} levels on average, {100 * differ / count:.1f} % of pixels by > 8")
    if args.json:
        args.json.write_text(json.dumps({"scenario": scn.name, "size": [width, height],
                                         "source": args.source, "frames": count, **rows,
                                         "ratio_wall": ratio_wall, "ratio_cpu": ratio_cpu,
                                         "chosen": str(chosen)}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
