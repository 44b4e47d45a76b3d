"""The benchmark's report: one record per suite x method, as JSON, CSV and Markdown (the
pictures: ``pdmsim.bench_plots``).

``summarize(rows)`` reduces the rows of ``pdmsim.bench.runner`` to records; the table's
columns (``SUMMARY_COLUMNS``) are explained by ``COLUMN_LEGEND``, which the Markdown carries.
"""
from __future__ import annotations

import csv
import io

import numpy as np

def summarize(rows: list[dict], methods: list[str] | None = None) -> list[dict]:
    """One record per (suite, method) over its rows (status ok, failed or error), sorted by
    suite and then in the order of ``methods`` (default: by name).

    - ``violation_rate``: mean over planned instances of check's violation rate [%] (plain radii);
    - ``success``: % of instances with a feasible plan (plain radii, continuous time included);
      ``success_margin`` the same with the tracker's margins; ``executed_ok``: feasible, no
      MuJoCo contact and every goal reached;
    - ``path_length``: mean total path length [m] over planned instances; ``length_ratio`` mean
      of path length / straight-line lower bound over planned instances, ``length_ratio_success``
      over the successful ones;
    - ``time_median_s``, ``time_p90_s``: planning time over all instances; ``cpu_time_median_s``
      the median of the planner's own CPU time (``plan_cpu_time_s``: other work on a shared machine
      left out; None for rows that do not have it);
    - ``contacts_mean``, ``contact_free``: MuJoCo contact events per executed plan, % of
      executed plans with none; ``min_clearance_*``: the smallest over the suite [m];
    - ``goals_reached``: % of all agents on their goal at the end of the simulation.
    """
    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        if r["status"] in ("ok", "failed", "error"):
            groups.setdefault((r["suite"], r["method"]), []).append(r)
    out = []
    for (suite, method), rs in groups.items():
        n = len(rs)
        planned = [r for r in rs if r.get("planned")]
        executed = [r for r in planned if r.get("contacts") is not None]
        succ = [r for r in rs if r.get("success")]
        times = [r["plan_time_s"] for r in rs if r.get("plan_time_s") is not None]
        cpu = [r["plan_cpu_time_s"] for r in rs if r.get("plan_cpu_time_s") is not None]

        def mean(xs):
            xs = [x for x in xs if x is not None]
            return float(np.mean(xs)) if xs else None

        def pct(k):
            return 100.0 * sum(bool(r.get(k)) for r in rs) / n

        def lowest(k):
            xs = [r[k] for r in executed if r.get(k) is not None]
            return float(min(xs)) if xs else None

        agents = sum(r["n_agents"] for r in rs)
        out.append({
            "suite": suite, "method": method, "instances": n, "planned": len(planned),
            "errors": sum(r["status"] == "error" for r in rs),
            "violation_rate": mean(r.get("violation_rate") for r in planned),
            "success": pct("success"), "success_margin": pct("success_margin"),
            "executed_ok": pct("executed_ok"),
            "path_length": mean(r.get("path_length") for r in planned),
            "length_ratio": mean(r.get("length_ratio") for r in planned),
            "length_ratio_success": mean(r.get("length_ratio") for r in succ),
            "time_median_s": float(np.median(times)) if times else None,
            "time_p90_s": float(np.percentile(times, 90)) if times else None,
            "cpu_time_median_s": float(np.median(cpu)) if cpu else None,
            "contacts_mean": mean(r.get("contacts") for r in executed),
            "contact_free": (100.0 * sum(r["contacts"] == 0 for r in executed) / len(executed)
                             if executed else None),
            "min_clearance_agent_agent": lowest("min_clearance_agent_agent"),
            "min_clearance_agent_obstacle": lowest("min_clearance_agent_obstacle"),
            "goals_reached": 100.0 * sum(r.get("goals_reached") or 0 for r in rs) / agents,
            "own_start": own_start(rs),
        })
    rank = {m: k for k, m in enumerate(methods or sorted({s["method"] for s in out}))}
    out.sort(key=lambda s: (s["suite"], rank.get(s["method"], len(rank)), s["method"]))
    return out


SUMMARY_COLUMNS = (
    ("suite", "suite", "{}"), ("method", "method", "{}"), ("instances", "n", "{}"),
    ("planned", "planned", "{}"), ("violation_rate", "viol %", "{:.3g}"),
    ("success", "success %", "{:.0f}"), ("success_margin", "succ+m %", "{:.0f}"),
    ("executed_ok", "exec ok %", "{:.0f}"), ("path_length", "length m", "{:.3f}"),
    ("length_ratio", "len/LB", "{:.3f}"), ("length_ratio_success", "len/LB ok", "{:.3f}"),
    ("time_median_s", "t med s", "{:.3g}"), ("time_p90_s", "t p90 s", "{:.3g}"),
    ("cpu_time_median_s", "cpu med s", "{:.3g}"),
    ("contacts_mean", "contacts", "{:.2f}"), ("contact_free", "no-contact %", "{:.0f}"),
    ("min_clearance_agent_agent", "clr aa mm", "{:.2f}", 1000.0),
    ("min_clearance_agent_obstacle", "clr ao mm", "{:.2f}", 1000.0),
    ("goals_reached", "goals %", "{:.0f}"), ("own_start", "own start %", "{:.0f}"),
)


SUMMARY_FIELDS = ("suite", "method", "instances", "planned", "errors", "violation_rate", "success",
                  "success_margin", "executed_ok", "path_length", "length_ratio",
                  "length_ratio_success", "time_median_s", "time_p90_s", "cpu_time_median_s", "contacts_mean",
                  "contact_free", "min_clearance_agent_agent", "min_clearance_agent_obstacle",
                  "goals_reached", "own_start")


# What each column of the Markdown table means (printed under it, and in summary.md).
COLUMN_LEGEND = (
    ("n", "instances run"), ("planned", "instances with a plan"),
    ("viol %", "mean violation rate of the planned instances (check, plain radii)"),
    ("success %", "instances with a feasible plan (plain radii, continuous time included)"),
    ("succ+m %", "the same with every radius grown by the tracker's margin"),
    ("exec ok %", "feasible, no MuJoCo contact and every goal reached"),
    ("length m", "mean total path length of the planned instances"),
    ("len/LB", "mean path length / straight-line lower bound, planned instances (below 1 only "
               "when robots stop short of their goals: see goals %)"),
    ("len/LB ok", "the same over the successful instances"),
    ("t med s", "median planning time"), ("t p90 s", "90th percentile of the planning time"),
    ("cpu med s", "median CPU time of the planner's own process (other work on the machine left out)"),
    ("contacts", "mean MuJoCo contact events per executed plan"),
    ("no-contact %", "executed plans without contact"),
    ("clr aa mm", "smallest agent-agent clearance in MuJoCo over the suite [mm]"),
    ("clr ao mm", "smallest agent-obstacle clearance in MuJoCo over the suite [mm]"),
    ("goals %", "agents on their goal at the end of the simulation"),
    ("own start %", "plans whose route is the method's own (a diffusion plan's first projection "
                    "certified from the model's sample, a projection from its input) rather than "
                    "the repair's re-routed or prioritized start; - for planners that say nothing"),
)


def own_start(rows: list[dict]) -> float | None:
    """Share [%] of the rows that name a start whose start is the method's own (``sample`` or
    ``input``); None when no row names one."""
    named = [r["start"] for r in rows if r.get("start") is not None]
    return 100.0 * sum(s in ("sample", "input") for s in named) / len(named) if named else None


def legend_markdown() -> str:
    """The column legend as Markdown lines."""
    return "\n".join(f"- `{name}`: {what}" for name, what in COLUMN_LEGEND) + "\n"


def summary_markdown(summary: list[dict]) -> str:
    """The summary as a Markdown table (``-`` where a figure is missing)."""
    head = [c[1] for c in SUMMARY_COLUMNS]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for s in summary:
        cells = []
        for col in SUMMARY_COLUMNS:
            v = s.get(col[0])
            scale = col[3] if len(col) > 3 else None
            cells.append("-" if v is None else col[2].format(v * scale if scale else v))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def to_csv(rows: list[dict], fields) -> str:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(fields), extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: ("" if r.get(k) is None else r.get(k)) for k in fields})
    return buf.getvalue()
