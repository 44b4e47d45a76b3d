"""The stages strung together: simulate (+ render) a plan, and the end-to-end demo."""
from __future__ import annotations

import shutil
import sys
import tempfile
from pathlib import Path

import numpy as np

from .errors import InputError
from .scenario import Scenario

VIDEO_FPS = 25.0
DEMO_FAMILY = "obstacle-dense"
DEMO_FILES = ("scenario.json", "plan.json", "check.json", "simulate.json", "plan.png", "run.mp4")
# Simulation steps times agents: the run keeps about ten numbers per agent and step, so this
# bounds its memory near 1 GB.
MAX_SIM_AGENT_STEPS = 10_000_000
MAX_FORCE_N = 1e9  # MuJoCo flags controls above 1e10 (mjMAXVAL) as unstable
MAX_VIDEO_FRAMES = 30_000  # 20 minutes of video at 25 frames a second


def check_simulation_size(scn: Scenario, video: bool = False) -> None:
    """Refuse a run too long to simulate (or render) within the memory limits above."""
    from .world import TIMESTEP

    duration = (scn.horizon - 1) * scn.dt + 1.0  # plus the settling and blending time
    steps = duration / TIMESTEP
    if steps * scn.n_agents > MAX_SIM_AGENT_STEPS:
        raise InputError(f"simulate: (H-1)*dt = {(scn.horizon - 1) * scn.dt:.4g} s for {scn.n_agents} "
                         f"agents is {steps * scn.n_agents:.3g} agent-steps of {TIMESTEP * 1e3:g} ms, "
                         f"more than the limit {MAX_SIM_AGENT_STEPS:.0e}")
    if video and duration * VIDEO_FPS > MAX_VIDEO_FRAMES:
        raise InputError(f"--video: {duration:.4g} s of simulated time is more than the limit of "
                         f"{MAX_VIDEO_FRAMES} frames at {VIDEO_FPS:g} frames a second")


def simulate_and_render(scn: Scenario, trajectories: np.ndarray, *, video: str | None = None,
                        camera: str = "top", width: int = 320, height: int = 240):
    """Execute ``trajectories`` (N, H, 2) in MuJoCo; with ``video``, render the run to it.

    Returns the ``Execution``. Frames are recorded at ``VIDEO_FPS`` of simulated time so the
    video plays back in real time, with the time and the contacts marked on them.
    """
    from .execute import simulate
    from .world import build_world

    check_simulation_size(scn, video=video is not None)
    world = build_world(scn)
    force = float(np.max(world.force_limit))
    if not force <= MAX_FORCE_N:
        raise InputError(f"simulate: the motors need {force:.3g} N (vmax and radius set it), more "
                         f"than {MAX_FORCE_N:g} N, beyond which MuJoCo's integration is unstable")
    if video is None:
        return simulate(scn, trajectories, world=world)
    from .playback import render_execution

    every = max(1, int(round(1.0 / (VIDEO_FPS * world.model.opt.timestep))))
    ex = simulate(scn, trajectories, world=world, record_every=every)
    render_execution(world, ex, video, camera=camera, width=width, height=height, plan=trajectories)
    return ex


def _demo_target(out_dir: Path) -> Path:
    """Check that ``out_dir`` may receive the demo: its parent exists, and it is absent or a
    folder holding only a previous demo's files (replaced at the end)."""
    if not out_dir.parent.is_dir():
        raise InputError(f"--out: {out_dir}: folder {str(out_dir.parent)!r} does not exist")
    if out_dir.is_symlink() or (out_dir.exists() and not out_dir.is_dir()):
        raise InputError(f"--out: {out_dir}: exists and is not a folder; refusing to replace it")
    if out_dir.is_dir():
        other = sorted(p.name for p in out_dir.iterdir() if p.name not in DEMO_FILES)
        if other:
            raise InputError(f"--out: {out_dir}: holds files the demo did not write "
                             f"({other[0]!r}); give a new or empty folder")
    return out_dir


def run_demo(out_dir: Path, scenario_path: str | None = None, method: str | None = None,
             seed: int = 0, family: str = DEMO_FAMILY, size: tuple[int, int] = (480, 360),
             progress: bool = True) -> int:
    """Generate (or load) -> plan -> check -> simulate -> video + PNG into ``out_dir``.

    The files are built in a temporary folder beside ``out_dir`` and renamed onto it at the
    end, so an error or an interrupt leaves nothing (and a previous demo folder as it was).
    Prints where the outputs are. Returns the exit status: 0 when the plan is feasible and
    the run made no contact, 1 otherwise (the outputs are written), or 1 with nothing
    written when no planner returned a plan. Methods: ``method``, else those of the planner
    registry's ``demo_methods()`` that are available, best first, until one plan is feasible.
    ``progress``: a bar over the stages on stderr (when it is a terminal).
    """
    from planners.registry import available, demo_methods, handles

    from .progress import Stages
    from .scenario import load_scenario

    out_dir = _demo_target(Path(out_dir))
    if scenario_path is None:
        from .generators import generate

        scn = generate(family, seed=seed)
    else:
        scn = load_scenario(scenario_path)
    print(f"scenario {scn.name} ({scn.family}): {scn.n_agents} agents, {scn.n_all_obstacles} obstacles, H={scn.horizon}")

    methods = [method] if method else [m for m in demo_methods() if available(m) and handles(m, scn)]
    stages = Stages(3, "demo", enabled=progress)  # the plan, the plot, the run
    try:
        return _plan_and_run(scn, methods, out_dir, seed, size, stages)
    finally:
        stages.close()


def _plan_and_run(scn: Scenario, methods: list[str], out_dir: Path, seed: int,
                  size: tuple[int, int], stages) -> int:
    """The demo after its scenario is known: plan with ``methods`` in turn, then write."""
    from planners.registry import plan

    from .constraints import check
    from .fileio import defer, write_json_atomic
    from .plan import Plan, save_plan
    from .plot import plot_plan, verdict_title
    from .scenario import save_scenario

    outcome, used, report = None, None, None
    for k, name in enumerate(methods):
        with stages.step(f"plan ({name})", count=False):
            outcome, used = plan(name, scn, seed=seed), name
            report = None if outcome.trajectories is None else check(scn, outcome.trajectories)
        if report is not None and report.feasible:
            break
        found = "an infeasible plan" if report is not None else "no plan"
        nxt = f"; trying {methods[k + 1]}" if k + 1 < len(methods) else ""
        print(f"  {name}: {found}{nxt}", file=sys.stderr)
    stages.advance()
    if report is None:
        print(f"pdmsim demo: no planner produced a plan for {scn.name}; nothing written", file=sys.stderr)
        return 1

    tmp = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.", dir=out_dir.parent))
    try:
        traj = outcome.trajectories
        save_scenario(scn, tmp / "scenario.json")
        save_plan(Plan(scn.name, used, scn.dt, traj, {**outcome.info, "feasible": report.feasible}),
                  tmp / "plan.json")
        print(f"plan ({used}, {outcome.info.get('time_s', 0):.2f} s): "
              f"{'feasible' if report.feasible else 'INFEASIBLE'}, path length {report.path_length:.4f} m, "
              f"violation rate {report.violation_rate:.3g}%, continuous collisions {report.continuous_collisions}")
        with stages.step("plot"):
            plot_plan(scn, traj, tmp / "plan.png", title=verdict_title(scn, used, report))
        with stages.step("simulate and render"):
            ex = simulate_and_render(scn, traj, video=str(tmp / "run.mp4"), width=size[0], height=size[1])
        sim = ex.to_json()
        write_json_atomic(tmp / "check.json", report.to_json())
        write_json_atomic(tmp / "simulate.json", sim)
        print(f"simulated {sim['sim_time_s']:.2f} s: {sim['contacts']} contact events, "
              f"goals reached {sim['goals_reached']}/{scn.n_agents}, "
              f"max tracking error {sim['max_tracking_error']:.4g} m")
        for line in ex.causes:
            print(f"FAILED {line}")
        for f in DEMO_FILES:
            print(f"  {out_dir / f}")

        def commit():
            old = None
            if out_dir.exists():
                old = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.old.", dir=out_dir.parent))
                out_dir.rename(old / "x")
            try:
                tmp.rename(out_dir)
            except BaseException:
                if old is not None:  # put the previous demo back
                    (old / "x").rename(out_dir)
                raise
            if old is not None:
                shutil.rmtree(old, ignore_errors=True)

        defer(commit, lambda: shutil.rmtree(tmp, ignore_errors=True))
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return 0 if report.feasible and ex.ok else 1
