"""``pdmsim plot``: a plan drawn as a picture, with the referee's verdict in the title."""
from __future__ import annotations

from pathlib import Path

from pdmsim.errors import InputError

from . import common

NAME = "plot"
HELP = "draw a plan as a picture"


def add_arguments(p) -> None:
    p.description = ("Draw a plan: obstacles, each agent's start (a hollow circle with its "
                     "number), goal (filled) and path, with check's verdict in the title. The "
                     "picture is written either way; the exit status is check's: 0 feasible, "
                     "1 infeasible.")
    p.add_argument("scenario", metavar="SCENARIO", help="scenario file (.json)")
    p.add_argument("plan", metavar="PLAN", help="plan file (.json)")
    common.out_option(p, "image to write: .png, .svg or .pdf")
    common.examples(p, "pdmsim generate obstacle-dense --seed 3 -o scenario.json",
                    "pdmsim plan scenario.json --method pp -o plan.json",
                    "pdmsim plot scenario.json plan.json -o plan.png",
                    "pdmsim plot scenario.json plan.json -o plan.svg")


def run(a) -> int:
    from pdmsim.constraints import check
    from pdmsim.plot import IMAGE_SUFFIXES, plot_plan, verdict_title

    if Path(a.out).suffix.lower() not in IMAGE_SUFFIXES:
        raise InputError(f"--out: {a.out}: expected a .png, .svg or .pdf file name")
    common.output(a.out, a.scenario, a.plan)
    scn, pl = common.load_pair(a.scenario, a.plan)
    report = check(scn, pl.trajectories)
    plot_plan(scn, pl.trajectories, a.out, title=verdict_title(scn, pl.method, report))
    print(f"wrote {a.out}: {'feasible' if report.feasible else 'INFEASIBLE'}")
    return 0 if report.feasible else 1
