"""``pdmsim dataset``: training data, each instance solved by the prioritized planner."""
from __future__ import annotations

import json
import sys
from pathlib import Path

from pdmsim.errors import InputError

from . import common

NAME = "dataset"
HELP = "build a training dataset with the prioritized planner"
SAVES_PROGRESS = True  # an interrupted build saves what it solved as NAME.partial.npz


def add_arguments(p) -> None:
    from pdmsim.dataset import DEFAULT_TIME_LIMIT, MAX_COUNT, MAX_TIME_LIMIT, MAX_WORKERS

    p.description = (
        "Generate COUNT instances of each SPEC, solve them with the prioritized planner, smooth "
        "each plan while it stays feasible, and write the solved ones to one npz (padded to the "
        "largest agent and obstacle counts; format in docs/dataset.md). The summary (JSON) goes "
        "to stdout, and to --summary FILE if named. OUT only ever receives a complete build with "
        "at least one solved instance: on Ctrl-C or SIGTERM what was solved goes to OUT's name "
        "with .partial.npz (never replacing a file) and the exit status is 130 (143 on SIGTERM); "
        "a build that solved nothing writes nothing and exits 1.")
    p.add_argument("specs", nargs="+", metavar="SPEC",
                   help="FAMILY[:AGENTS[:OBSTACLES]], e.g. obstacle-dense:8:30 or agent-dense:64 "
                        "(counts left out: --agents/--obstacles, else the family's default)")
    p.add_argument("--count", type=int, required=True, metavar="K",
                   help=f"instances per SPEC (1 to {MAX_COUNT})")
    p.add_argument("--seed", type=int, default=0,
                   help="base seed, 0 to 2**63-1; instance k uses a hash of (seed, k) (default: 0)")
    p.add_argument("--workers", type=int, default=None, metavar="W",
                   help=f"processes (1 to {MAX_WORKERS}; default: every core)")
    p.add_argument("--agents", type=int, default=None, metavar="N",
                   help="agents, for SPECs that give none")
    p.add_argument("--obstacles", type=int, default=None, metavar="M",
                   help="obstacles, for SPECs that give none")
    p.add_argument("--time-limit", type=float, default=None, metavar="S",
                   help=f"planner seconds per instance (above 0, at most {MAX_TIME_LIMIT:g}; "
                        f"default {DEFAULT_TIME_LIMIT:g})")
    p.add_argument("--no-smooth", action="store_true",
                   help="keep the planner's lattice paths (no smoothing and re-projection)")
    p.add_argument("--summary", default=None, metavar="FILE",
                   help="also write the summary to FILE (an existing FILE only with --force)")
    p.add_argument("--force", action="store_true", help="let --summary replace an existing FILE")
    common.progress_option(p)
    p.add_argument("-o", "--out", required=True, metavar="FILE",
                   help="the dataset, a .npz file (required; its folder must exist; written when "
                        "the build has finished)")
    common.examples(p, "pdmsim dataset obstacle-dense:4 --count 20 --seed 1 -o od4.npz",
                    "pdmsim dataset obstacle-dense:4 narrow-corridor:2 agent-dense:32 circle-swap:16 "
                    "--count 200 -o d.npz")


def run(a) -> int:
    from pdmsim.dataset import build_dataset
    from pdmsim.fileio import check_output_path, write_json_atomic
    from pdmsim.progress import active

    if a.summary is not None:
        summary_file = check_output_path(a.summary)
        if Path(a.summary).resolve() == Path(a.out).resolve():
            raise InputError(f"--summary: {a.summary}: the same file as -o")
        if summary_file.exists() and not a.force:
            raise InputError(f"--summary: {a.summary}: exists; add --force to replace it")
    kw = {} if a.time_limit is None else {"time_limit": a.time_limit}
    try:
        summary = build_dataset(a.specs, a.count, a.out, seed=a.seed, workers=a.workers,
                                n_agents=a.agents, n_obstacles=a.obstacles,
                                smooth=not a.no_smooth, progress=active(not a.no_progress), **kw)
    except InputError as err:  # the library names its arguments; the command names its options
        raise common.renamed(err, {"count": "--count", "seed": "--seed", "workers": "--workers",
                                   "time_limit": "--time-limit", "output": "-o"}) from None
    print(json.dumps(summary, allow_nan=False))
    if a.summary is not None:
        write_json_atomic(a.summary, summary)
    sm = summary["smoothing"]
    lengths = (f"path length {sm['length_before_m']:.2f} -> {sm['length_after_m']:.2f} m "
               f"({sm['smoothed']} of {summary['solved']} smoothed)")
    if summary["interrupted"]:
        where = (f"{summary['solved']} solved instances in {summary['file']} (partial); "
                 if summary["file"] else "nothing solved; ")
        print(f"pdmsim dataset: interrupted after {summary['attempted']} of {summary['requested']} "
              f"instances: {where}{a.out} not touched", file=sys.stderr)
        return 130
    if summary["file"] is None:
        print(f"pdmsim dataset: no instance solved ({summary['failures']}); nothing written",
              file=sys.stderr)
        return 1
    print(f"pdmsim dataset: wrote {summary['file']}: {summary['solved']} of {summary['attempted']} "
          f"instances solved in {summary['time_s']:.1f} s, {lengths}", file=sys.stderr)
    return 0
