"""Benchmark: simulated seconds per wall second of ``pdmsim.execute.simulate``, and ms per
rendered 320x240 frame, for 4, 16 and 64 agents. Prints one table; all numbers from this run.

``vs bare`` is the execution's rate (the whole ``simulate`` call: tracker schedule, stepping
loop with the control law, contact accounting, verdict; the world built once, outside) over
the rate of bare ``mj_step`` on the same model for as many steps (agents resting on the
grid: every neighbour pair inside the gap, so the collision pass reports the same pairs),
best of the repeats each, the two interleaved so that both see the same machine load.
The agents carry amax (4 s^-1 x vmax, the generators' default): the realistic motors.

The plans are deliberately busy for the contact pass: agents on a square grid whose
neighbours are 0.04 m apart surface to surface (inside MuJoCo's 0.05 m clearance gap, so every
step reports every neighbour pair), all moving in parallel lanes at full speed, with one
obstacle beside each column. Collisions play no part (there are none).

    python scripts/bench_sim.py [--agents 4 16 64] [--repeats 3]
    python scripts/bench_sim.py --scenario S.json [--plan P.json | --rest] [--repeats 3]

With ``--scenario`` it times ``simulate`` of one given plan instead (``--plan``; default the
straight line, ``--rest`` every robot held at its start), the world built once: wall and
CPU time of the call, simulated seconds per wall and per CPU second, the CPU time of bare
``mj_step`` at rest for as many steps, the contact events, best of the repeats.
"""
from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from pdmsim.execute import simulate  # noqa: E402
from pdmsim.scenario import Scenario  # noqa: E402
from pdmsim.world import build_world  # noqa: E402

RADIUS, SURFACE_GAP, VMAX, DT, HORIZON = 0.025, 0.04, 0.5, 0.1, 65
AMAX = 4.0 * VMAX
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
    # a smooth wave 0 -> 1 -> 0 of period 2 LEG, within vmax and amax: 0.5 - 0.5 cos
    s = 0.5 - 0.5 * np.cos(np.pi * h / LEG)
    travel = min(travel, 2 * VMAX * DT * LEG / np.pi, 2 * AMAX * (DT * LEG / np.pi) ** 2 * 0.99)
    traj = starts[:, None, :] + s[None, :, None] * np.array([0.0, travel])
    obst = np.stack([np.full(side, width - 0.02), 0.05 + RADIUS + np.arange(side) * pitch], axis=1)
    scn = Scenario(name=f"lanes-{n}", family="bench", workspace=np.array([[0.0, 0.0], [width, height]]),
                   horizon=HORIZON, dt=DT, starts=starts, goals=starts.copy(),
                   radii=np.full(n, RADIUS), vmax=np.full(n, VMAX),
                   obstacle_centers=obst, obstacle_radii=np.full(side, 0.01), amax=np.full(n, AMAX))
    return scn, traj


def bare_steps(world, steps: int, clock=time.perf_counter) -> float:
    """Seconds on ``clock`` (wall by default) of ``steps`` bare mj_step calls on the world's
    model, agents at rest."""
    m = world.model
    d = mujoco.MjData(m)
    d.qpos[:] = world.initial_qpos()
    step = mujoco.mj_step
    t0 = clock()
    for _ in range(steps):
        step(m, d)
    return clock() - t0


def bench_sim(n: int, repeats: int) -> dict:
    scn, traj = lanes_scenario(n)
    world = build_world(scn)
    best, bare = None, np.inf
    for _ in range(repeats):
        ex = simulate(scn, traj, world=world)
        steps = round(ex.sim_time_s / world.model.opt.timestep)
        bare = min(bare, bare_steps(world, steps))
        if best is None or ex.wall_time_s < best.wall_time_s:
            best = ex
    assert best.ok, best.causes
    return {"sim_s": best.sim_time_s, "loop_s": best.loop_wall_time_s, "total_s": best.wall_time_s,
            "us_per_step": 1e6 * best.loop_wall_time_s / steps, "contacts": best.contacts,
            "err_mm": 1e3 * best.max_tracking_error, "bare_s": bare, "vs_bare": bare / best.wall_time_s}


def bench_plan(scn_path: Path, plan_path: Path | None, rest: bool, repeats: int) -> int:
    """Print the timing of ``simulate`` of one plan (module docstring)."""
    from pdmsim.plan import load_plan
    from pdmsim.scenario import load_scenario

    scn = load_scenario(scn_path)
    if rest:
        plan, what = np.repeat(scn.starts[:, None], scn.horizon, axis=1), "rest"
    elif plan_path is not None:
        plan, what = load_plan(plan_path).trajectories, str(plan_path)
    else:
        plan, what = scn.straight_line(), "straight line"
    world = build_world(scn)
    best, best_cpu, bare = None, np.inf, np.inf
    for _ in range(repeats):
        c0 = time.process_time()
        ex = simulate(scn, plan, world=world)
        cpu = time.process_time() - c0
        steps = round(ex.sim_time_s / world.model.opt.timestep)
        bare = min(bare, bare_steps(world, steps, clock=time.process_time))
        best_cpu = min(best_cpu, cpu)
        if best is None or ex.wall_time_s < best.wall_time_s:
            best = ex
    print(f"{scn.name}: {scn.n_agents} agents, {scn.n_all_obstacles} obstacles, plan {what}; "
          f"best of {repeats}")
    print(f"  {best.sim_time_s:.2f} s simulated in {best.wall_time_s:.3f} s wall "
          f"({best.sim_time_s / best.wall_time_s:.2f}x real time) and {best_cpu:.3f} s CPU "
          f"({best.sim_time_s / best_cpu:.2f}x real time on CPU); bare mj_step at rest for as "
          f"many steps {bare:.3f} s CPU ({1e6 * bare / steps:.0f} us a step)")
    print(f"  {best.contacts} contact events, goals {best.goals_reached}/{scn.n_agents}, "
          f"min clearance {best.min_clearance}")
    return 0


def bench_render_ms(n: int) -> float | str:
    # ----------------------------------------------------------------- rendering (pdmsim/render.py)
    try:
        from pdmsim.playback import bench_render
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
    ap.add_argument("--scenario", type=Path, default=None, help="time simulate of one plan in this scenario")
    ap.add_argument("--plan", type=Path, default=None, help="with --scenario: the plan (default: the straight line)")
    ap.add_argument("--rest", action="store_true", help="with --scenario: every robot held at its start")
    args = ap.parse_args(argv)
    if args.scenario is not None:
        return bench_plan(args.scenario, args.plan, args.rest, args.repeats)
    rows = []
    for n in args.agents:
        r = bench_sim(n, args.repeats)
        r["render"] = "skipped" if args.no_render else bench_render_ms(n)
        rows.append((n, r))
    print(f"{'agents':>6} {'sim s':>6} {'loop s':>7} {'x real time':>11} {'us/step':>8} "
          f"{'total s':>8} {'bare s':>7} {'vs bare':>7} {'contacts':>8} {'err mm':>7} {'ms/frame 320x240':>17}")
    for n, r in rows:
        ren = r["render"]
        ren = f"{ren:.2f}" if isinstance(ren, float) else ren
        print(f"{n:>6} {r['sim_s']:>6.2f} {r['loop_s']:>7.3f} {r['sim_s'] / r['loop_s']:>11.1f} "
              f"{r['us_per_step']:>8.1f} {r['total_s']:>8.3f} {r['bare_s']:>7.3f} {r['vs_bare']:>7.2f} "
              f"{r['contacts']:>8} {r['err_mm']:>7.3f} {ren:>17}")
    print("x real time = simulated s / wall s of the stepping loop (best of repeats); total s adds "
          "the tracker schedule, contact accounting and verdict (world built once, outside); "
          "vs bare = bare mj_step's wall s for as many steps / total s (target >= 0.5).")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
