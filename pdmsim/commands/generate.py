"""``pdmsim generate``: a seeded, solvable scenario of a family."""
from __future__ import annotations

from pdmsim.errors import InputError

from . import common

NAME = "generate"
HELP = "generate a scenario of a family"
# what --obstacles counts where it is not cylinders
OBSTACLE_KIND = {"warehouse": "shelves (boxes)", "rooms": "cylinders of clutter",
                 "crossing": "moving cylinders"}


def _counts(which: int) -> str:
    """'family default (min-max)' for every family that takes the count."""
    from pdmsim.generators import FAMILIES, count_limits

    parts = []
    for f in FAMILIES:
        lim = count_limits(f)[which]
        if lim is None:
            continue
        default, lo, hi = lim
        shown = {"agent-dense": "4, none above 32 agents", "wide": "drawn"}.get(f) if default is None else default
        kind = f" {OBSTACLE_KIND[f]}" if which and f in OBSTACLE_KIND else ""
        parts.append(f"{f} {shown}{kind} ({lo}-{hi})")
    return "; ".join(parts)


def add_arguments(p) -> None:
    from pdmsim.generators import FAMILIES

    families = ", ".join(FAMILIES)
    p.description = (f"Generate a seeded, solvable scenario (every agent alone has a free path "
                     f"within its speed budget) and write it as JSON. Families: {families}.")
    common.examples(p, "pdmsim generate obstacle-dense --seed 3 -o scenario.json",
                    "pdmsim generate agent-dense --agents 32 --seed 1 -o crowd.json",
                    "pdmsim generate warehouse -o warehouse.json")
    p.add_argument("family", metavar="FAMILY", help=f"one of: {families}")
    p.add_argument("--seed", type=common.seed, default=0, help="random seed (default: 0)")
    p.add_argument("--agents", type=common.count, default=None, metavar="N",
                   help=f"number of agents; default and range per family: {_counts(0)}")
    p.add_argument("--obstacles", type=common.count, default=None, metavar="M",
                   help=f"number of obstacles (cylinders unless said), default and range per family: "
                        f"{_counts(1)}; narrow-corridor builds its own walls")
    p.add_argument("--name", default=None,
                   help="scenario name (default: the family's prefix and the seed, e.g. od-0003)")
    common.out_option(p, "scenario file to write (.json)")


def run(a) -> int:
    from pdmsim.fileio import check_output_path
    from pdmsim.generators import generate
    from pdmsim.scenario import check_text, save_scenario

    check_output_path(a.out)
    if a.name is not None:
        check_text(a.name, "--name")
    try:
        scn = generate(a.family, seed=a.seed, n_agents=a.agents, n_obstacles=a.obstacles, name=a.name)
    except InputError as err:  # the generator names its arguments; the command names its options
        raise common.renamed(err, common.GENERATOR_OPTIONS) from None
    save_scenario(scn, a.out)
    print(f"wrote {a.out}: {scn.family}, {scn.n_agents} agents, {scn.n_all_obstacles} obstacles "
          f"(scenario {scn.name}, {scn.horizon} waypoints {scn.dt:g} s apart)")
    return 0
