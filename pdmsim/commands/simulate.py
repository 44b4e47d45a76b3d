"""``pdmsim simulate``: execute a plan in MuJoCo with the tracker, count contacts, render."""
from __future__ import annotations

from pathlib import Path

from pdmsim.errors import InputError

from . import common

NAME = "simulate"
HELP = "execute a plan in MuJoCo and count contacts"


def add_arguments(p) -> None:
    p.description = ("Execute a plan in MuJoCo with the tracking controller, count contacts and "
                     "optionally render a video. Exit 1 when a robot made contact, missed its goal "
                     "or lost its plan beyond the tracker's bound, with one FAILED line per cause.")
    p.add_argument("scenario", metavar="SCENARIO", help="scenario file (.json)")
    p.add_argument("plan", metavar="PLAN", help="plan file (.json)")
    p.add_argument("--video", default=None, metavar="FILE",
                   help="write a video of the run: .mp4 or .gif (default: none)")
    p.add_argument("--size", type=common.size, default=(480, 360), metavar="WxH",
                   help="video size in pixels (default: 480x360)")
    p.add_argument("--camera", default="top", choices=("top", "tilted"),
                   help="video camera (default: top)")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of lines")
    common.progress_option(p)
    common.examples(p, "pdmsim generate obstacle-dense --seed 3 -o scenario.json",
                    "pdmsim plan scenario.json --method pp -o plan.json",
                    "pdmsim simulate scenario.json plan.json",
                    "pdmsim simulate scenario.json plan.json --video run.mp4 --size 640x480 --camera tilted")


def run(a) -> int:
    """Exit 0 when no robot made contact, every goal was reached and every robot followed its
    plan within the tracker's bound; else 1, with one line per cause (``Execution.causes``)."""
    import numpy as np

    from pdmsim.pipeline import simulate_and_render
    from pdmsim.progress import spinner
    from pdmsim.render import VIDEO_SUFFIXES

    if a.video is not None:
        if Path(a.video).suffix.lower() not in VIDEO_SUFFIXES:
            raise InputError(f"--video: {a.video}: expected a .mp4 or .gif file name")
        common.output(a.video, a.scenario, a.plan)
    scn, pl = common.load_pair(a.scenario, a.plan)
    with spinner("simulate and render" if a.video else "simulate",
                 enabled=not a.no_progress and a.video is not None):
        ex = simulate_and_render(scn, pl.trajectories, video=a.video, camera=a.camera,
                                 width=a.size[0], height=a.size[1])
    out = ex.to_json()
    if a.json:
        common.print_json(out, "simulate --json")
    else:
        mc = {k: "n/a" if v is None else f"{v:.4g} m" for k, v in out["min_clearance"].items()}
        reached = [t for t in ex.goal_times if t is not None]
        worst = int(np.argmax(ex.tracking_errors / ex.tracking_bounds))
        print(f"{out['contacts']} contact events ({out['contact_steps']} steps), "
              f"goals reached {out['goals_reached']}/{scn.n_agents}"
              f"{f' (the last at {max(reached):.2f} s)' if reached else ''}, "
              f"min clearance agent-agent {mc['agent_agent']}, agent-obstacle {mc['agent_obstacle']}")
        print(f"max tracking error {out['max_tracking_error']:.4g} m (agent {worst}: "
              f"{ex.tracking_errors[worst]:.4g} m of its bound {ex.tracking_bounds[worst]:.4g} m), "
              f"max force {100 * ex.max_force_ratio:.0f}% of the motor limit")
        for line in ex.causes:
            print(f"FAILED {line}")
        if a.video:
            print(f"wrote {a.video}: {a.size[0]}x{a.size[1]} video, {a.camera} camera")
    return 0 if ex.ok else 1
