"""``pdmsim demo``: generate, plan, check, simulate and render into a folder."""
from __future__ import annotations

from pathlib import Path

from pdmsim.errors import InputError

from . import common

NAME = "demo"
HELP = "generate, plan, check, simulate and render into a folder"


def add_arguments(p) -> None:
    from planners.registry import ALL_METHODS, demo_methods

    from pdmsim.generators import FAMILIES
    from pdmsim.pipeline import DEMO_FAMILY

    p.description = ("Generate (or load) a scenario, plan it, check the plan, simulate it and "
                     "render it into a folder. The folder is built beside and renamed at the end: "
                     "an error leaves nothing.")
    p.add_argument("-o", "--out", default="demo_out", metavar="DIR",
                   help="folder for the outputs; its parent must exist; a previous demo folder "
                        "there is replaced (default: demo_out)")
    p.add_argument("--scenario", default=None, metavar="FILE",
                   help="scenario file to use instead of generating one (not with --family)")
    p.add_argument("--family", default=None, metavar="FAMILY",
                   help=f"family to generate: {', '.join(FAMILIES)} (default: {DEMO_FAMILY})")
    p.add_argument("--method", default=None, choices=ALL_METHODS, metavar="METHOD",
                   help=f"planner, one of {', '.join(ALL_METHODS)} (pdmsim plan --help describes "
                        f"them; default: the first of {', '.join(demo_methods())} that is available "
                        "and finds a feasible plan)")
    p.add_argument("--seed", type=common.seed, default=0,
                   help="seed for the generator and the planner (default: 0)")
    p.add_argument("--size", type=common.size, default=(480, 360), metavar="WxH",
                   help="video size in pixels (default: 480x360)")
    common.progress_option(p)
    common.examples(p, "pdmsim demo --out demo_out",
                    "pdmsim demo --family circle-swap --method pp --seed 2 -o cs_demo")


def run(a) -> int:
    from pdmsim.pipeline import DEMO_FAMILY, run_demo

    if a.scenario is not None and a.family is not None:
        raise InputError("--family: not with --scenario (the scenario file is used as it is)")
    try:
        return run_demo(out_dir=Path(a.out), scenario_path=a.scenario, method=a.method, seed=a.seed,
                        family=a.family or DEMO_FAMILY, size=a.size, progress=not a.no_progress)
    except InputError as err:  # the generator names its arguments; the command names its options
        raise common.renamed(err, {"family": "--family", "seed": "--seed"}) from None
