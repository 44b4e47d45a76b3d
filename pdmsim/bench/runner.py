"""The benchmark runner: every method on every instance of the suites, checked and executed.

``run_bench(suites, methods, out_dir)`` plans each (suite, instance, method) in worker
processes, checks the plan (``pdmsim.constraints.check``, plain and with the tracker's
margins), executes it in MuJoCo with the tracker (``pdmsim.execute.simulate``) and appends one
row per plan to ``out_dir/rows.jsonl`` as it finishes. A rerun with the same ``out_dir``
skips the rows already there (resume). At the end it writes, atomically:

- ``rows.csv``: the same rows as a table;
- ``summary.json`` / ``summary.csv`` / ``summary.md``: one record per suite x method
  (``report.summarize``), plus the methods that were unavailable and why;
- with ``plots``, ``plots/SUITE.png`` (``pdmsim.bench_plots.plot_summary``).

Methods: the names of the planner registry (``planners.registry``). A method whose planner
raises ``InputError`` or ``ImportError`` (a missing checkpoint, pyrvo not installed) is
*unavailable*: its rows are not written (a later resume runs them), and the summary says why.

Seeds: the planner seed of instance k is ``instance_seed(seed, k)`` (``pdmsim.dataset``),
the same for every method, so a run is reproducible by ``seed``; planning *times* depend on
the machine and its load.

Suites: ``pdmsim.bench.suites`` (suite files, folders of scenario files, scenario files).
"""
from __future__ import annotations

import json
import math
import os
import time
from pathlib import Path

import numpy as np

from pdmsim import interrupts
from pdmsim.errors import InputError
from pdmsim.fileio import check_output_path, write_json_atomic, write_text_atomic
from pdmsim.scenario import Scenario

from .executors import EXECUTORS, default_workers, executor_stream
from .report import SUMMARY_FIELDS, legend_markdown, summarize, summary_markdown, to_csv
from .suites import load_suites

ROWS = "rows.jsonl"

# Row fields, in CSV column order (None where a plan or a simulation is missing).
ROW_FIELDS = (
    "suite", "instance", "index", "method", "seed", "time_limit_s", "status", "reason", "n_agents", "n_obstacles",
    "plan_time_s", "plan_cpu_time_s", "eval_time_s", "start", "planned", "success", "success_margin", "violation_rate",
    "violation_rate_margin", "max_violation", "continuous_collisions", "path_length",
    "straight_length", "length_ratio", "contacts", "contact_steps", "contact_pairs",
    "min_clearance_agent_agent", "min_clearance_agent_obstacle", "goals_reached",
    "max_tracking_error", "executed_ok",
)


# ------------------------------------------------------------------ one plan

def plan_method(method: str, scn: Scenario, seed: int,
                time_limit: float | None = None) -> tuple[np.ndarray | None, dict]:
    """Trajectories (N, H, 2) or None, and the planner's info. ``time_limit`` [s]: the
    planner's hard stop (None: the method's default; methods without one ignore it).
    Raises InputError if unavailable."""
    from planners.registry import plan

    out = plan(method, scn, seed=seed, **({} if time_limit is None else {"time_limit": time_limit}))
    return out.trajectories, dict(out.info)


def plan_start(info: dict) -> str | None:
    """Where a plan's route came from, for the methods that say so: a diffusion plan's
    ``first_start`` (``sample``: the model's own sample certified locally; ``rerouted`` or
    ``prioritized``: the repair's), a projection's certificate ``start`` (``input``,
    ``rerouted``, ``prioritized``); None for planners that build their own routes."""
    start = info.get("first_start")
    if start is None and isinstance(info.get("certificate"), dict):
        start = info["certificate"].get("start")
    return None if start is None else str(start)


def evaluate(scn: Scenario, trajectories: np.ndarray | None) -> dict:
    """The row's figures for one plan (N, H, 2), or for no plan (None): check and simulate."""
    n = scn.n_agents
    straight = float(np.linalg.norm(scn.goals - scn.starts, axis=1).sum())
    row = {k: None for k in ROW_FIELDS[ROW_FIELDS.index("planned"):]}
    row.update(planned=trajectories is not None, success=False, success_margin=False,
               straight_length=straight, goals_reached=0, executed_ok=False)
    if trajectories is None:
        return row
    if not np.all(np.isfinite(trajectories)):  # check's comparisons would pass NaN quietly
        row["reason"] = "plan has non-finite waypoints; not checked or simulated"
        return row
    from pdmsim.constraints import check
    from pdmsim.execute import simulate
    from pdmsim.margins import check_with_margins

    plain = check(scn, trajectories)
    margin = check_with_margins(scn, trajectories)
    row.update(success=plain.feasible, success_margin=margin.feasible,
               violation_rate=plain.violation_rate, violation_rate_margin=margin.violation_rate,
               max_violation=plain.max_violation, continuous_collisions=plain.continuous_collisions,
               path_length=plain.path_length,
               length_ratio=plain.path_length / straight if straight > 0 else None)
    ex = simulate(scn, trajectories).to_json()
    row.update(contacts=ex["contacts"], contact_steps=ex["contact_steps"],
               contact_pairs=len({tuple(p["geoms"]) for p in ex["pairs"]}),
               min_clearance_agent_agent=ex["min_clearance"]["agent_agent"],
               min_clearance_agent_obstacle=ex["min_clearance"]["agent_obstacle"],
               goals_reached=ex["goals_reached"], max_tracking_error=ex["max_tracking_error"],
               executed_ok=bool(plain.feasible and ex["contacts"] == 0 and ex["goals_reached"] == n))
    return row


def unavailable_reason(method: str, err: Exception) -> str:
    """Why ``method`` cannot run, without a leading method name (the summary names it once)."""
    why = str(err)
    for prefix in (f"--method {method}: ", f"{method}: "):
        if why.startswith(prefix):
            return why[len(prefix):]
    return why


def run_one(task: tuple) -> dict:
    """Plan, check and execute one (suite, instance, method); runs in a worker process."""
    suite, k, method, seed, time_limit, scn_dict = task
    scn = Scenario.from_dict(scn_dict, source=f"{suite} instance {k}")
    row = {"suite": suite, "instance": scn.name, "index": k, "method": method, "seed": seed,
           "time_limit_s": time_limit, "status": "ok", "reason": "", "n_agents": scn.n_agents, "n_obstacles": scn.n_all_obstacles}
    t0, c0 = time.perf_counter(), time.process_time()
    try:
        traj, info = plan_method(method, scn, seed, time_limit)
    except (InputError, ImportError) as err:  # e.g. no checkpoint; orca without pyrvo
        return {**row, "status": "unavailable", "reason": unavailable_reason(method, err)}
    except Exception as err:  # a planner crash is a result of this row, not of the run
        return {**row, "status": "error", "reason": f"{type(err).__name__}: {err}"}
    row["plan_time_s"] = time.perf_counter() - t0
    row["plan_cpu_time_s"] = time.process_time() - c0  # this worker's CPU: the load of other work left out
    row["start"] = plan_start(info)
    if traj is None:
        row.update(status="failed", reason=str(info.get("reason", "no plan")))
    else:
        row["reason"] = str(info.get("reason", ""))
    t1 = time.perf_counter()
    try:
        figures = evaluate(scn, traj)
        note = figures.pop("reason", None)
        row.update(figures)
        if note:
            row["reason"] = "; ".join(x for x in (row["reason"], note) if x)
    except Exception as err:
        return {**row, "status": "error", "reason": f"evaluation: {type(err).__name__}: {err}"}
    row["eval_time_s"] = time.perf_counter() - t1
    return row


# ------------------------------------------------------------------ rows on disk

def _key(row: dict) -> tuple:
    return (row["suite"], row["instance"], row["method"])


def read_rows(path: Path) -> list[dict]:
    """Rows of a ``rows.jsonl`` (a torn last line from a killed run is dropped); the last
    row of each (suite, instance, method) wins."""
    if not path.exists():
        return []
    rows = {}
    for n, line in enumerate(path.read_text().splitlines(), 1):
        try:
            r = json.loads(line)
        except json.JSONDecodeError:
            continue
        except (RecursionError, ValueError) as err:  # nested too deep, an integer too long
            what = "nested too deeply" if isinstance(err, RecursionError) else str(err)
            raise InputError(f"{path}: line {n}: not a row of pdmsim bench ({what}); "
                             "choose another -o") from None
        if isinstance(r, dict) and all(k in r for k in ("suite", "instance", "method")):
            rows[_key(r)] = r
    return list(rows.values())


def _jsonable(x):
    if isinstance(x, (np.floating, float)):
        return float(x) if math.isfinite(x) else None
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    return x


def _append_row(fh, row: dict) -> None:
    fh.write(json.dumps({k: _jsonable(row.get(k)) for k in ROW_FIELDS}, allow_nan=False) + "\n")
    fh.flush()
    os.fsync(fh.fileno())


# ------------------------------------------------------------------ the run

def run_bench(suites: list[str], methods: list[str], out_dir: str | Path, *,
              instances: int | None = None, workers: int | None = None, seed: int = 0,
              plots: bool = False, progress: bool = True, executor: str = "process",
              time_limit: float | None = None, ray_address: str | None = None) -> dict:
    """Run the benchmark (module docstring); returns the summary dict also written to disk.

    ``instances``: the first K instances of each suite (None: all). ``workers``: processes
    (None: every core this process may use; 1: in this process). ``executor``: ``process``
    (multiprocessing) or ``ray`` (a local Ray instance of ``workers`` CPUs; the optional
    extra ``pdmsim[ray]``); ``ray_address``: with ``ray``, the address of a running Ray cluster
    whose nodes all have pdmsim installed (its CPUs replace ``workers``). ``time_limit`` [s]: every planner's hard stop (None: each
    method's default); a rerun resumes only rows planned with the same limit.
    """
    if executor not in EXECUTORS:
        raise InputError(f"--executor: unknown {executor!r}; choose from {', '.join(EXECUTORS)}")
    if ray_address is not None and executor != "ray":
        raise InputError(f"--ray-address: needs --executor ray, got --executor {executor}")
    from planners.registry import ALL_METHODS as known

    bad = [m for m in methods if m not in known]
    if bad or not methods:
        raise InputError(f"--methods: unknown {', '.join(bad) or '(none given)'}; choose from {', '.join(known)}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise InputError(f"--seed: must be an integer >= 0, got {seed!r}")
    if instances is not None and instances < 1:
        raise InputError(f"--instances: must be at least 1, got {instances}")
    if time_limit is not None and not (isinstance(time_limit, (int, float, np.number))
                                       and math.isfinite(time_limit) and time_limit > 0):
        raise InputError(f"--time-limit: must be a number of seconds > 0, got {time_limit!r}")
    time_limit = None if time_limit is None else float(time_limit)
    workers = default_workers() if workers is None else workers
    if workers < 1:
        raise InputError(f"--workers: must be at least 1, got {workers}")
    loaded = load_suites(suites)
    from pdmsim.dataset import instance_seed

    out_dir = Path(out_dir)
    rows_path = out_dir / ROWS
    done = {}
    for r in read_rows(rows_path):
        if r["status"] in ("ok", "failed"):
            done[_key(r)] = r
    tasks, skipped = [], 0
    for s in loaded:
        for k, scn in enumerate(s.scenarios[:instances]):
            for m in methods:
                prev = done.get((s.name, scn.name, m))
                if prev is not None and prev["seed"] != instance_seed(seed, k):
                    raise InputError(f"{rows_path}: holds rows of another --seed; choose another -o")
                if prev is not None and prev.get("time_limit_s") != time_limit:
                    raise InputError(f"{rows_path}: holds rows of another --time-limit; choose another -o")
                if prev is None:
                    tasks.append((s.name, k, m, instance_seed(seed, k), time_limit, scn.to_dict()))
                else:
                    skipped += 1
    check_output_path(out_dir, folder=True)  # the folder named is made; its parents are not
    out_dir.mkdir(exist_ok=True)
    if rows_path.exists() and rows_path.stat().st_size:
        with open(rows_path, "rb") as fh:
            fh.seek(-1, os.SEEK_END)
            torn = fh.read(1) != b"\n"
        if torn:  # a killed run's half line stays on its own line, which read_rows drops
            with open(rows_path, "a") as fh:
                fh.write("\n")
    from pdmsim.progress import bar as progress_bar

    unavailable: dict[str, str] = {}
    new_rows, interrupted = [], False
    t0 = time.perf_counter()
    bar = progress_bar(len(tasks), "bench", "plan", enabled=progress)
    signalled = interrupts.received()  # a signal recorded before this run is not this run's
    try:
        with open(rows_path, "a") as fh, executor_stream(tasks, run_one, workers, executor, ray_address) as stream:
            for row in stream:
                if interrupts.received() != signalled:
                    # a solver in this process (one worker) swallowed the signal, as CasADi's
                    # IPOPT does: this row was cut by it, so it is not kept, and the run stops
                    raise KeyboardInterrupt
                bar.update(1)
                bar.set_postfix_str(f"{row['suite']} {row['method']}", refresh=False)
                if row["status"] == "unavailable":
                    unavailable.setdefault(row["method"], row["reason"])
                    continue
                _append_row(fh, row)
                new_rows.append(row)
    except KeyboardInterrupt:
        interrupted = True
    finally:
        bar.close()
    elapsed = time.perf_counter() - t0
    wanted = {(s.name, scn.name) for s in loaded for scn in s.scenarios[:instances]}
    rows = [r for r in read_rows(rows_path)
            if (r["suite"], r["instance"]) in wanted and r["method"] in methods]
    rows.sort(key=lambda r: (r["suite"], r["index"], methods.index(r["method"])))
    summary = summarize(rows, methods)
    result = {
        "format": "pdmsim.bench/1", "suites": [s.name for s in loaded], "methods": list(methods),
        "seed": seed, "time_limit_s": time_limit, "instances": instances, "workers": workers, "executor": executor,
        "rows": len(rows),
        "rows_this_run": len(new_rows), "skipped_done": skipped, "wall_time_s": round(elapsed, 2),
        "interrupted": interrupted, "unavailable": unavailable, "summary": summary,
    }
    write_text_atomic(out_dir / "rows.csv", to_csv(rows, ROW_FIELDS))
    result["summary"] = [{k: _jsonable(v) for k, v in s.items()} for s in summary]
    write_json_atomic(out_dir / "summary.json", result)
    write_text_atomic(out_dir / "summary.csv", to_csv(summary, SUMMARY_FIELDS))
    write_text_atomic(out_dir / "summary.md", summary_markdown(summary) + "\n" + legend_markdown())
    if plots and summary:
        from pdmsim.bench_plots import plot_summary

        result["plots"] = [str(p) for p in plot_summary(summary, out_dir / "plots")]
    return result
