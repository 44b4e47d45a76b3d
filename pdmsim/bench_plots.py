"""The benchmark's pictures: one PNG per suite, four large panels comparing the methods.

- **success**: the share of instances whose plan is feasible (the referee) beside the share
  of robots that reached their goals in MuJoCo; a method can reach every goal and still
  fail (contacts), or stop short of them (ORCA's robots that deadlock);
- **length / lower bound** (the sum of straight-line distances): above 1 by how much the
  paths detour. A value under 1 is possible only for robots that did not arrive, so every
  bar whose robots did not all reach their goals says so ("goals 88 %");
- **plan time**: median per instance (bar) and 90th percentile (whisker), log scale;
- **MuJoCo contacts** per plan, with the referee's violation rate on each bar.

``plot_summary(summary, out_dir)`` takes the summary rows of :mod:`pdmsim.bench.report` (dicts
keyed by ``report.SUMMARY_FIELDS``); ``summary_from_markdown`` reads them back from a
``summary.md`` table, so the pictures can be redrawn from a published table::

    python -m pdmsim.bench_plots docs/bench/summary.md -o docs/bench
"""
from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

SUCCESS_COLOR = "#2f6db5"
GOALS_COLOR = "#9cc3e6"
FAIL_COLOR = "#c9c9c9"
TIME_COLOR = "#5a9e5a"
CONTACT_COLOR = "#c0504d"
FONT = 11


def plot_summary(summary: list[dict], out_dir: Path) -> list[Path]:
    """One PNG per suite (``out_dir/SUITE.png``, written atomically); returns the paths."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from .fileio import atomic_path

    out_dir = Path(out_dir)
    out_dir.mkdir(exist_ok=True)
    paths = []
    for suite in sorted({s["suite"] for s in summary}):
        rows = [s for s in summary if s["suite"] == suite]
        fig = Figure(figsize=(11.0, 7.5), dpi=80, layout="constrained")
        FigureCanvasAgg(fig)
        axes = fig.subplots(2, 2)
        names = [s["method"] for s in rows]
        x = np.arange(len(rows))
        _success(axes[0, 0], rows, x)
        _length(axes[0, 1], rows, x)
        _time(axes[1, 0], rows, x)
        _contacts(axes[1, 1], rows, x)
        for ax in axes.ravel():
            ax.set_xticks(x, names, fontsize=FONT)
            ax.tick_params(axis="y", labelsize=FONT - 1)
            ax.grid(axis="y", color="0.88", linewidth=0.8)
            ax.set_axisbelow(True)
        n = int(max((s.get("instances") or 0) for s in rows))
        fig.suptitle(f"{suite}: {n} instances per method", fontsize=FONT + 3)
        path = out_dir / f"{suite}.png"
        with atomic_path(path) as tmp:
            fig.savefig(tmp, format="png")
        paths.append(path)
    return paths


def _val(s: dict, key: str) -> float:
    v = s.get(key)
    return float("nan") if v is None else float(v)


def _success(ax, rows, x) -> None:
    succ = [_val(s, "success") for s in rows]
    goals = [_val(s, "goals_reached") for s in rows]
    ax.bar(x - 0.2, np.nan_to_num(succ), 0.4, color=SUCCESS_COLOR, label="feasible plans %")
    ax.bar(x + 0.2, np.nan_to_num(goals), 0.4, color=GOALS_COLOR, label="goals reached in MuJoCo %")
    for k, (a, b) in enumerate(zip(succ, goals)):
        for dx, v in ((-0.2, a), (0.2, b)):
            if math.isfinite(v):
                ax.text(k + dx, v + 1.5, f"{v:.0f}", ha="center", va="bottom", fontsize=FONT - 2)
    ax.set_ylim(0, 118)
    ax.set_title("success", fontsize=FONT + 1)
    ax.legend(fontsize=FONT - 2, loc="upper right", frameon=False, ncols=2)


def _length(ax, rows, x) -> None:
    ratio = [_val(s, "length_ratio") for s in rows]
    goals = [_val(s, "goals_reached") for s in rows]
    colors = [SUCCESS_COLOR if _val(s, "success") > 0 else FAIL_COLOR for s in rows]
    ax.bar(x, np.nan_to_num(ratio), 0.6, color=colors)
    ax.axhline(1.0, color="0.2", linewidth=1.0, linestyle="--")
    top = np.nanmax(ratio + [1.0]) if any(math.isfinite(r) for r in ratio) else 1.0
    for k, (r, g) in enumerate(zip(ratio, goals)):
        if not math.isfinite(r):
            continue
        note = f"{r:.2f}" if not (math.isfinite(g) and g < 99.5) else f"{r:.2f}\ngoals {g:.0f} %"
        ax.text(k, r + 0.01 * top, note, ha="center", va="bottom", fontsize=FONT - 2)
    ax.set_ylim(0, 1.3 * top)
    ax.set_title("path length / lower bound (grey: no feasible plan)", fontsize=FONT + 1)


def _time(ax, rows, x) -> None:
    med = np.array([_val(s, "time_median_s") for s in rows])
    p90 = np.array([_val(s, "time_p90_s") for s in rows])
    ok = np.isfinite(med) & (med > 0)
    ax.bar(x[ok], med[ok], 0.6, color=TIME_COLOR)
    up = np.where(np.isfinite(p90) & ok, np.maximum(p90 - med, 0), 0)[ok]
    ax.errorbar(x[ok], med[ok], yerr=[np.zeros_like(up), up], fmt="none", ecolor="0.2",
                capsize=4, linewidth=1.2)
    for k in np.flatnonzero(ok):
        ax.text(k, med[k] * 0.8, _seconds(med[k]), ha="center", va="top", fontsize=FONT - 2,
                color="white" if med[k] > 0 else "black")
    if ok.any():
        ax.set_yscale("log")
        ax.set_ylim(med[ok].min() / 3, max(np.nanmax(p90[ok]) if np.isfinite(p90[ok]).any() else 0,
                                           med[ok].max()) * 3)
    ax.set_title("plan time [s]: median (bar), 90th percentile (whisker)", fontsize=FONT + 1)


def _seconds(t: float) -> str:
    return f"{t:.2g}" if t >= 0.01 else f"{t:.0e}"


def _contacts(ax, rows, x) -> None:
    con = [_val(s, "contacts_mean") for s in rows]
    viol = [_val(s, "violation_rate") for s in rows]
    ax.bar(x, np.nan_to_num(con), 0.6, color=CONTACT_COLOR)
    top = max([c for c in con if math.isfinite(c)] + [1.0])
    for k, (c, v) in enumerate(zip(con, viol)):
        label = "-" if not math.isfinite(v) else f"{v:.2g} %"
        ax.text(k, (c if math.isfinite(c) else 0) + 0.02 * top, f"{c:.3g}\nviol. {label}"
                if math.isfinite(c) else f"viol. {label}", ha="center", va="bottom",
                fontsize=FONT - 2)
    ax.set_ylim(0, 1.35 * top)
    ax.set_title("MuJoCo contact events per plan (viol.: referee's violation rate)",
                 fontsize=FONT + 1)


def summary_from_markdown(text: str) -> list[dict]:
    """The summary rows of a ``summary.md`` table (``bench.report.summary_markdown``'s columns;
    ``-`` reads as missing, the mm columns back in metres)."""
    from .bench.report import SUMMARY_COLUMNS

    lines = [ln.strip() for ln in text.splitlines() if ln.strip().startswith("|")]
    if len(lines) < 2:
        return []
    head = [c.strip() for c in lines[0].strip("|").split("|")]
    by_label = {col[1]: col for col in SUMMARY_COLUMNS}
    out = []
    for line in lines[2:]:
        cells = [c.strip() for c in line.strip("|").split("|")]
        row = {}
        for label, cell in zip(head, cells):
            col = by_label.get(label)
            if col is None:
                continue
            key = col[0]
            if key in ("suite", "method"):
                row[key] = cell
            elif cell in ("-", ""):
                row[key] = None
            else:
                v = float(cell)
                row[key] = v / col[3] if len(col) > 3 else v
        out.append(row)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m pdmsim.bench_plots",
                                 description="Draw the benchmark's per-suite PNGs from a summary.md table.")
    ap.add_argument("summary", type=Path, help="a summary.md written by pdmsim bench")
    ap.add_argument("-o", "--out", type=Path, required=True, help="folder for SUITE.png")
    a = ap.parse_args(argv)
    rows = summary_from_markdown(a.summary.read_text(encoding="utf-8"))
    if not rows:
        print(f"{a.summary}: no summary table found", file=sys.stderr)
        return 2
    for p in plot_summary(rows, a.out):
        print(p)
    return 0


if __name__ == "__main__":
    sys.exit(main())
