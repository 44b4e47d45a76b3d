"""``pdmsim bench``: methods of the planner registry on suites or a user's own scenarios."""
from __future__ import annotations

import sys

from . import common

NAME = "bench"
HELP = "run methods on benchmark suites or scenario files: check, execute, summarize"
SAVES_PROGRESS = True  # rows.jsonl grows as plans finish; a rerun resumes from it


def add_arguments(p) -> None:
    from planners.registry import ALL_METHODS, bench_methods

    from pdmsim.bench.runner import EXECUTORS
    from pdmsim.bench.suites import SUITES_DIR
    from pdmsim.dataset import MAX_WORKERS

    shipped = " ".join(sorted(q.stem for q in SUITES_DIR.glob("*.json")))

    default = ",".join(bench_methods())
    p.description = (
        "Plan every instance with every method, check and execute each plan, and write one row "
        "per plan (rows.jsonl, rows.csv) and a summary per suite x method (summary.json, .csv, "
        ".md, whose legend explains the columns). Rows are appended as plans finish: a rerun with "
        "the same -o resumes, and Ctrl-C or SIGTERM keeps the finished rows and their summary "
        "(exit 130 / 143).")
    p.add_argument("suites", nargs="+", metavar="SUITE",
                   help=f"a suite file or a name in assets/suites/ ({shipped}), a folder of scenario "
                        "files (one suite named after the folder), or scenario files (together one suite named 'scenarios')")
    p.add_argument("--methods", default=default, metavar="M,M,...",
                   help=f"comma-separated, from: {', '.join(ALL_METHODS)} (default: {default})")
    p.add_argument("--instances", type=common.int_in(1, 100_000, "instances"), default=None,
                   metavar="K", help="the first K instances of each suite (default: all)")
    p.add_argument("--workers", type=common.int_in(1, MAX_WORKERS, "workers"), default=None, metavar="W",
                   help=f"processes, 1 to {MAX_WORKERS} (default: every core)")
    p.add_argument("--seed", type=common.seed, default=0,
                   help="base planner seed; instance k is planned with a hash of (seed, k) "
                        "(default: 0)")
    p.add_argument("--time-limit", type=common.time_limit, default=None, metavar="S",
                   help="seconds each plan may take, a hard stop, for every method that has a limit "
                        "(default: each method's own, as in pdmsim plan); a rerun with the same -o "
                        "needs the same limit")
    p.add_argument("--plots", action="store_true", help="also write plots/SUITE.png")
    p.add_argument("--executor", default="process", choices=EXECUTORS,
                   help="worker processes (default) or Ray (pip install 'pdmsim[ray]'): a local "
                        "instance of --workers CPUs, or the cluster at --ray-address")
    p.add_argument("--ray-address", default=None, metavar="HOST:PORT",
                   help="with --executor ray: run on the Ray cluster at this address (started with "
                        "'ray start --head' on one machine and 'ray start --address=HOST:PORT' on the "
                        "others, each with pdmsim installed; 'auto': the cluster this machine belongs to); "
                        "every CPU of the cluster is used")
    common.progress_option(p)
    p.add_argument("-o", "--out", required=True, metavar="DIR",
                   help="output folder: rows.jsonl, rows.csv, summary.*; its parent must exist; "
                        "rerun to resume")
    common.examples(p, "pdmsim bench OD1 --methods pp,straight --instances 2 -o bench_out",
                    "pdmsim generate circle-swap --seed 1 -o cs.json",
                    "pdmsim bench cs.json --methods pp,project,straight -o my_bench",
                    "pdmsim bench SCALE128 --methods pp --instances 2 --time-limit 120 -o big_bench")


def run(a) -> int:
    from pdmsim.bench.report import summary_markdown
    from pdmsim.bench.runner import run_bench

    methods = [m.strip() for m in a.methods.split(",") if m.strip()]
    res = run_bench(a.suites, methods, a.out, instances=a.instances, workers=a.workers,
                    seed=a.seed, time_limit=a.time_limit, plots=a.plots, progress=not a.no_progress, executor=a.executor,
                    ray_address=a.ray_address)
    print(summary_markdown(res["summary"]), end="")
    for m, why in res["unavailable"].items():
        print(f"unavailable: {m}: {why}", file=sys.stderr)
    print(f"{res['rows_this_run']} plans this run, {res['skipped_done']} resumed, "
          f"{res['wall_time_s']:.1f} s; results in {a.out} (summary.md explains the columns)")
    return 130 if res["interrupted"] else 0
