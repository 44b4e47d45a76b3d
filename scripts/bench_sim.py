"""Benchmark: simulated seconds per wall second of ``pdmsim.execute.simulate``, and ms per
rendered 320x240 frame, for 4, 16 and 64 agents. Prints one table; all numbers from this run.

The plans are deliberately busy for the contact pass: agents on a square grid whose
neighbours are 0.04 m apart surface to surface (inside MuJoCo's 0.05 m clearance gap, so every
step reports every neighbour pair), all moving in parallel lanes at full speed, with one
obstacle beside each column. Collisions play no part (there are none).

    python scripts/bench_sim.py [--agents 4 16 64] [--repeats 3]
"""
from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from pdmsim.execute import simulate  # noqa: E402
from pdmsim.scenario import Scenario  # noqa: E402
from pdmsim.world import build_world  # noqa: E402

RADIUS, SURFACE_GAP, VMAX, DT, HORIZON = 0.025, 0.04, 0.5, 0.1, 65
LEG = 4  # waypoints per leg of the zig-zag: 0.2 m out at vmax, U-turn, back


def lanes_scenario(n: int) -> tuple[Scenario, np.ndarray]:
    """n agents on a grid zig-zagging along +y lanes at vmax, an obstacle beside each row.

    Returns the scenario (goal = start) and the plan (n, HORIZON, 2).
    """
    side = int(math.ceil(math.sqrt(n)))
    pitch = 2 * RADIUS + SURFACE_GAP
    travel = LEG * VMAX * DT
    width = side * pitch + 0.1
    height = side * pitch + travel + 0.1
    ij = np.array([(k % side, k // side) for k in range(n)], dtype=float)
    starts = 0.05 + RADIUS + ij * pitch
    h = np.arange(HORIZON)
    s = 1.0 - np.abs((h % (2 * LEG)) - LEG) / LEG   # triangle wave 0 -> 1 -> 0, period 2 LEG
    traj = starts[:, None, :] + s[None, :, None] * np.array([0.0, travel])
    obst = np.stack([np.full(side, width - 0.02), 0.05 + RADIUS + np.arange(side) * pitch], axis=1)
    scn = Scenario(name=f"lanes-{n}", family="bench", workspace=np.array([[0.0, 0.0], [width, height]]),
                   horizon=HORIZON, dt=DT, starts=starts, goals=starts.copy(),
                   radii=np.full(n, RADIUS), vmax=np.full(n, VMAX),
                   obstacle_centers=obst, obstacle_radii=np.full(side, 0.01))
    return scn, traj


def bench_sim(n: int, repeats: int) -> dict:
    scn, traj = lanes_scenario(n)
    world = build_world(scn)
    best = None
    for _ in range(repeats):
        ex = simulate(scn, traj, world=world)
        if best is None or ex.loop_wall_time_s < best.loop_wall_time_s:
            best = ex
    steps = round(best.sim_time_s / world.model.opt.timestep)
    return {"sim_s": best.sim_time_s, "loop_s": best.loop_wall_time_s, "total_s": best.wall_time_s,
            "us_per_step": 1e6 * best.loop_wall_time_s / steps, "contacts": best.contacts,
            "err_mm": 1e3 * best.max_tracking_error}


def bench_render_ms(n: int) -> float | str:
    # ----------------------------------------------------------------- rendering (pdmsim/render.py)
    try:
        from pdmsim.render import bench_render
    except ImportError as err:  # render.py not there yet: the lead finishes this section
        return f"n/a ({err})"
    try:
        return bench_render(n, n_frames=20, width=320, height=240)
    except Exception as err:  # no GL backend on this machine
        return f"n/a ({type(err).__name__})"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--agents", type=int, nargs="+", default=[4, 16, 64])
    ap.add_argument("--repeats", type=int, default=3, help="best of this many runs")
    ap.add_argument("--no-render", action="store_true")
    args = ap.parse_args(argv)
    rows = []
    for n in args.agents:
        r = bench_sim(n, args.repeats)
        r["render"] = "skipped" if args.no_render else bench_render_ms(n)
        rows.append((n, r))
    print(f"{'agents':>6} {'sim s':>6} {'loop s':>7} {'x real time':>11} {'us/step':>8} "
          f"{'total s':>8} {'contacts':>8} {'err mm':>7} {'ms/frame 320x240':>17}")
    for n, r in rows:
        ren = r["render"]
        ren = f"{ren:.2f}" if isinstance(ren, float) else ren
        print(f"{n:>6} {r['sim_s']:>6.2f} {r['loop_s']:>7.3f} {r['sim_s'] / r['loop_s']:>11.1f} "
              f"{r['us_per_step']:>8.1f} {r['total_s']:>8.3f} {r['contacts']:>8} {r['err_mm']:>7.3f} {ren:>17}")
    print("x real time = simulated s / wall s of the stepping loop (best of repeats); total s adds "
          "the tracker schedule and contact accounting (world built once, outside).")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
