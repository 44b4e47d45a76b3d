"""The stages strung together: simulate (+ render) a plan, and the end-to-end demo."""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from .scenario import Scenario

VIDEO_FPS = 25.0
DEMO_FAMILY = "obstacle-dense"
# Best first: the first method present that returns a feasible plan is used by the demo.
DEMO_METHODS = ("pdm", "pp", "scp", "straight")


def simulate_and_render(scn: Scenario, trajectories: np.ndarray, *, video: str | None = None,
                        camera: str = "top", width: int = 320, height: int = 240):
    """Execute ``trajectories`` (N, H, 2) in MuJoCo; with ``video``, render the run to it.

    Returns the ``Execution``. Frames are recorded at ``VIDEO_FPS`` of simulated time so the
    video plays back in real time.
    """
    from .execute import simulate
    from .world import build_world

    world = build_world(scn)
    if video is None:
        return simulate(scn, trajectories, world=world)
    from .render import render_execution

    every = max(1, int(round(1.0 / (VIDEO_FPS * world.model.opt.timestep))))
    ex = simulate(scn, trajectories, world=world, record_every=every)
    render_execution(world, ex, video, camera=camera, width=width, height=height)
    return ex


def run_demo(out_dir: Path, scenario_path: str | None = None, method: str | None = None,
             seed: int = 0, family: str = DEMO_FAMILY) -> int:
    """Generate (or load) -> plan -> check -> simulate -> video + PNG into ``out_dir``.

    Prints where the outputs are. Returns the exit status: 0 when the plan is feasible and
    the run made no contact.
    """
    from planners.registry import available, plan

    from .constraints import check
    from .plan import Plan, save_plan
    from .plot import plot_plan
    from .scenario import load_scenario, save_scenario

    if scenario_path is None:
        from .generators import generate

        scn = generate(family, seed=seed)
    else:
        scn = load_scenario(scenario_path)
    out_dir.mkdir(parents=True, exist_ok=True)
    save_scenario(scn, out_dir / "scenario.json")
    print(f"scenario {scn.name} ({scn.family}): {scn.n_agents} agents, {scn.n_obstacles} obstacles, H={scn.horizon}")

    outcome, used, report = None, None, None
    for name in ([method] if method else [m for m in DEMO_METHODS if available(m)]):
        outcome, used = plan(name, scn, seed=seed), name
        report = None if outcome.trajectories is None else check(scn, outcome.trajectories)
        if report is not None and report.feasible:
            break
        print(f"  {name}: no feasible plan, trying the next method", file=sys.stderr)
    if report is None:
        print(f"pdmsim demo: no planner produced a plan for {scn.name}", file=sys.stderr)
        return 1
    traj = outcome.trajectories
    save_plan(Plan(scn.name, used, scn.dt, traj, {**outcome.info, "feasible": report.feasible}),
              out_dir / "plan.json")
    print(f"plan ({used}, {outcome.info.get('time_s', 0):.2f} s): "
          f"{'feasible' if report.feasible else 'INFEASIBLE'}, path length {report.path_length:.4f} m, "
          f"violation rate {report.violation_rate:.3g}%, continuous collisions {report.continuous_collisions}")

    plot_plan(scn, traj, out_dir / "plan.png", title=f"{scn.name} - {used}")
    ex = simulate_and_render(scn, traj, video=str(out_dir / "run.mp4"))
    sim = ex.to_json()
    from .fileio import write_json_atomic

    write_json_atomic(out_dir / "check.json", report.to_json())
    write_json_atomic(out_dir / "simulate.json", sim)
    print(f"simulated {sim['sim_time_s']:.2f} s: {sim['contacts']} contact events, "
          f"goals reached {sim['goals_reached']}/{scn.n_agents}, "
          f"max tracking error {sim['max_tracking_error']:.4g} m")
    for f in ("scenario.json", "plan.json", "check.json", "simulate.json", "plan.png", "run.mp4"):
        print(f"  {out_dir / f}")
    return 0 if report.feasible and sim["contacts"] == 0 else 1
