"""The paper's tables 1-3 beside a `pdmsim bench` run, as Markdown.

    python scripts/paper_table.py BENCH_DIR            # BENCH_DIR: the -o of pdmsim bench

For NC1, NC2, OD1, OD2, AS1, AS2: the violation rate [%] and the total path length of PDM,
DM and GDM as the paper publishes them (../shared/paper.txt, tables "Performance Evaluation
on Narrow Corridors / Obstacle-dense / Agent-dense Scenarios"), then this project's from the
run's summary.json: the mean violation rate over planned instances (the paper's metric, plain
radii) and the mean total path length [m] (the paper does not give its unit or workspace
size), plus what the paper lacks: PDM's success (feasible in continuous time) and its MuJoCo
contact events per plan.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

# (violation rate % of PDM, DM, GDM), (path length of PDM, DM, GDM), as published
PAPER = {
    "NC1": ((0.0, 34.62, 0.96), (0.7867, 2.6766, 0.8235)),
    "NC2": ((0.0, 15.79, 5.26), (0.7521, 2.1293, 0.8398)),
    "OD1": ((0.0, 0.58, 0.48), (2.0087, 6.0228, 5.6979)),
    "OD2": ((0.0, 1.02, 0.58), (2.0457, 5.8585, 5.2771)),
    "AS1": ((0.31, 3.78, 0.54), (5.2021, 11.1599, 5.4932)),
    "AS2": ((0.17, 2.99, 0.37), (5.1631, 11.4114, 5.4081)),
}
METHODS = ("pdm", "dm", "gdm")


def _fmt(x, spec: str) -> str:
    return "-" if x is None else format(x, spec)


def table(summary: list[dict]) -> str:
    by = {(s["suite"], s["method"]): s for s in summary}
    lines = ["| suite | violation % paper (PDM / DM / GDM) | ours | path length paper | ours [m] "
             "| ours: PDM success %, contacts per plan |",
             "|---|---|---|---|---|---|"]
    for suite, (viol, length) in PAPER.items():
        ours = [by.get((suite, m)) for m in METHODS]
        if not any(ours):
            continue
        v = " / ".join(_fmt(o and o["violation_rate"], ".3g") for o in ours)
        p = " / ".join(_fmt(o and o["path_length"], ".3f") for o in ours)
        pdm = ours[0] or {}
        lines.append(f"| {suite} | {' / '.join(f'{x:g}' for x in viol)} | {v} | "
                     f"{' / '.join(f'{x:g}' for x in length)} | {p} | "
                     f"{_fmt(pdm.get('success'), '.0f')}, {_fmt(pdm.get('contacts_mean'), '.2f')} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 1:
        print("usage: python scripts/paper_table.py BENCH_DIR", file=sys.stderr)
        return 2
    path = Path(args[0]) / "summary.json"
    try:
        summary = json.loads(path.read_text())["summary"]
    except (OSError, ValueError, KeyError) as e:
        print(f"{path}: not a pdmsim bench summary ({e})", file=sys.stderr)
        return 2
    print(table(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
