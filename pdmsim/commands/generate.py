"""``pdmsim generate``: a seeded, solvable scenario of a family."""
from __future__ import annotations

from . import common

NAME = "generate"
HELP = "generate a scenario of a family"


def add_arguments(p) -> None:
    from pdmsim.generators import FAMILIES

    families = ", ".join(FAMILIES)
    p.description = f"Generate a seeded, solvable scenario. Families: {families}."
    p.add_argument("family", metavar="FAMILY", help=f"one of: {families}")
    p.add_argument("--seed", type=common.seed, default=0, help="random seed (default: 0)")
    p.add_argument("--agents", type=common.count, default=None,
                   help="number of agents (default: the family's: narrow-corridor 2, "
                        "obstacle-dense 4, agent-dense 16, circle-swap 8)")
    p.add_argument("--obstacles", type=common.count, default=None,
                   help="number of cylinders (default: the family's: obstacle-dense 20, "
                        "agent-dense 4 up to 32 agents, else 0)")
    p.add_argument("--name", default=None,
                   help="scenario name (default: the family's prefix and the seed, e.g. od-0000)")
    common.out_option(p, "scenario file to write (.json)")


def run(a) -> int:
    from pdmsim.fileio import check_output_path
    from pdmsim.generators import generate
    from pdmsim.scenario import check_text, save_scenario

    check_output_path(a.out)
    if a.name is not None:
        check_text(a.name, "--name")
    scn = generate(a.family, seed=a.seed, n_agents=a.agents, n_obstacles=a.obstacles, name=a.name)
    save_scenario(scn, a.out)
    print(f"wrote {a.out}: {scn.family}, {scn.n_agents} agents, {scn.n_all_obstacles} obstacles")
    return 0
