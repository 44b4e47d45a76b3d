"""The benchmark runner: every method on every instance of fixed suites, checked and executed.

``run_bench(suites, methods, out_dir)`` plans each (suite, instance, method) in worker
processes, checks the plan (``pdmsim.constraints.check``, plain and with the tracker's
margins), executes it in MuJoCo with the tracker (``pdmsim.execute.simulate``) and appends one
row per plan to ``out_dir/rows.jsonl`` as it finishes. A rerun with the same ``out_dir``
skips the rows already there (resume). At the end it writes, atomically:

- ``rows.csv``: the same rows as a table;
- ``summary.json`` / ``summary.csv`` / ``summary.md``: one record per suite x method
  (``summarize``), plus the methods that were unavailable and why;
- with ``plots``, ``plots/SUITE.png`` (``plot_summary``).

Methods: the names of ``planners.registry`` (pdm, dm, gdm, pp, scp, straight), plus
``project`` (the straight line projected with the projection's default method and the
tracker's margins) and ``orca`` (``planners.classical.orca``). A method whose planner raises
``InputError`` (e.g. the diffusion planners before they are built) is *unavailable*: its rows
are not written (a later resume runs them), and the summary says why.

Seeds: the planner seed of instance k is ``instance_seed(seed, k)`` (``pdmsim.dataset``),
the same for every method, so a run is reproducible by ``seed``; planning *times* depend on
the machine and its load.

Suite files (format ``pdmsim.suite/1``, written by ``scripts/make_suites.py``): a header
(name, family, counts, base seed, the index of each instance in its seed stream) and
``scenarios``, a list of ``pdmsim.scenario/1`` objects. docs/benchmark.md describes them.
"""
from __future__ import annotations

import contextlib
import csv
import io
import json
import math
import multiprocessing as mp
import os
import signal
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import numpy as np

from .errors import InputError
from .fileio import check_output_path, read_json, write_json_atomic, write_text_atomic
from .scenario import Scenario

SUITE_FORMAT = "pdmsim.suite/1"
SUITES_DIR = Path(__file__).resolve().parents[1] / "assets" / "suites"
EXTRA_METHODS = ("project", "orca")
DEFAULT_METHODS = ("pdm", "dm", "gdm", "pp", "project", "orca", "straight")
ROWS = "rows.jsonl"
EXECUTORS = ("process", "ray")

# Row fields, in CSV column order (None where a plan or a simulation is missing).
ROW_FIELDS = (
    "suite", "instance", "index", "method", "seed", "status", "reason", "n_agents", "n_obstacles",
    "plan_time_s", "eval_time_s", "planned", "success", "success_margin", "violation_rate",
    "violation_rate_margin", "max_violation", "continuous_collisions", "path_length",
    "straight_length", "length_ratio", "contacts", "contact_steps", "contact_pairs",
    "min_clearance_agent_agent", "min_clearance_agent_obstacle", "goals_reached",
    "max_tracking_error", "executed_ok",
)


# ------------------------------------------------------------------ suites

@dataclass
class Suite:
    """One suite file: ``name``, ``path``, ``header`` (every key but scenarios), ``scenarios``."""

    name: str
    path: Path
    header: dict
    scenarios: list[Scenario]


def suite_text(d: dict) -> str:
    """A suite dict as its file text: one header key per line, then one scenario per line."""
    lines = [f" {json.dumps(k)}: {json.dumps(v)}," for k, v in d.items() if k != "scenarios"]
    scns = ",\n".join("  " + json.dumps(s, separators=(",", ":")) for s in d["scenarios"])
    return "{\n" + "\n".join(lines) + '\n "scenarios": [\n' + scns + "\n ]\n}\n"


def suite_path(arg: str) -> Path:
    """A suite given as a file name, or as a name in assets/suites/ (``NC1`` -> NC1.json)."""
    p = Path(arg)
    if p.suffix == ".json" or p.exists():
        return p
    return SUITES_DIR / f"{arg}.json"


def load_suite(arg: str) -> Suite:
    """Read and validate a suite file; ``InputError`` names the file and the instance."""
    path = suite_path(arg)
    if not path.exists():
        known = sorted(q.stem for q in SUITES_DIR.glob("*.json"))
        raise InputError(f"{arg}: no such suite file or suite name (known: {', '.join(known)})")
    d = read_json(path)
    if not isinstance(d, dict) or d.get("format") != SUITE_FORMAT:
        raise InputError(f"{path}: format: expected {SUITE_FORMAT!r}")
    scns = d.get("scenarios")
    if not isinstance(scns, list) or not scns:
        raise InputError(f"{path}: scenarios: expected a non-empty list")
    scenarios = [Scenario.from_dict(s, source=f"{path} scenario {k}") for k, s in enumerate(scns)]
    names = [s.name for s in scenarios]
    if len(set(names)) != len(names):
        raise InputError(f"{path}: scenarios: instance names are not unique")
    header = {k: v for k, v in d.items() if k != "scenarios"}
    return Suite(str(d.get("name", path.stem)), path, header, scenarios)


# ------------------------------------------------------------------ one plan

def known_methods() -> tuple[str, ...]:
    from planners.registry import ALL_METHODS

    return tuple(ALL_METHODS) + tuple(m for m in EXTRA_METHODS if m not in ALL_METHODS)


def plan_method(method: str, scn: Scenario, seed: int) -> tuple[np.ndarray | None, dict]:
    """Trajectories (N, H, 2) or None, and the planner's info. Raises InputError if unavailable."""
    if method == "project":
        from planners.projection import project
        from planners.registry import TIME_LIMIT_S

        res = project(scn, scn.straight_line(), seed=seed, time_limit=TIME_LIMIT_S)
        return res.positions, {"certificate": res.certificate.to_dict()}
    if method == "orca":
        from planners.classical.orca import plan_orca

        res = plan_orca(scn, seed=seed)
        return res.trajectories, dict(res.stats)
    from planners.registry import plan

    out = plan(method, scn, seed=seed)
    return out.trajectories, dict(out.info)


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
    from .constraints import check
    from .execute import simulate
    from .margins import resolve_margins

    plain = check(scn, trajectories)
    margin = check(scn, trajectories, margins=resolve_margins(scn))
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


def run_one(task: tuple) -> dict:
    """Plan, check and execute one (suite, instance, method); runs in a worker process."""
    suite, k, method, seed, scn_dict = task
    scn = Scenario.from_dict(scn_dict, source=f"{suite} instance {k}")
    row = {"suite": suite, "instance": scn.name, "index": k, "method": method, "seed": seed,
           "status": "ok", "reason": "", "n_agents": scn.n_agents, "n_obstacles": scn.n_obstacles}
    t0 = time.perf_counter()
    try:
        traj, info = plan_method(method, scn, seed)
    except InputError as err:
        return {**row, "status": "unavailable", "reason": str(err)}
    except ImportError as err:  # e.g. orca without pyrvo
        return {**row, "status": "unavailable", "reason": f"{method}: {err}"}
    except Exception as err:  # a planner crash is a result of this row, not of the run
        return {**row, "status": "error", "reason": f"{type(err).__name__}: {err}"}
    row["plan_time_s"] = time.perf_counter() - t0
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
    for line in path.read_text().splitlines():
        try:
            r = json.loads(line)
        except json.JSONDecodeError:
            continue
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


# ------------------------------------------------------------------ summary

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
    - ``time_median_s``, ``time_p90_s``: planning time over all instances;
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
            "contacts_mean": mean(r.get("contacts") for r in executed),
            "contact_free": (100.0 * sum(r["contacts"] == 0 for r in executed) / len(executed)
                             if executed else None),
            "min_clearance_agent_agent": lowest("min_clearance_agent_agent"),
            "min_clearance_agent_obstacle": lowest("min_clearance_agent_obstacle"),
            "goals_reached": 100.0 * sum(r.get("goals_reached") or 0 for r in rs) / agents,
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
    ("contacts_mean", "contacts", "{:.2f}"), ("contact_free", "no-contact %", "{:.0f}"),
    ("min_clearance_agent_agent", "clr aa mm", "{:.2f}", 1000.0),
    ("min_clearance_agent_obstacle", "clr ao mm", "{:.2f}", 1000.0),
    ("goals_reached", "goals %", "{:.0f}"),
)


SUMMARY_FIELDS = ("suite", "method", "instances", "planned", "errors", "violation_rate", "success",
                  "success_margin", "executed_ok", "path_length", "length_ratio",
                  "length_ratio_success", "time_median_s", "time_p90_s", "contacts_mean",
                  "contact_free", "min_clearance_agent_agent", "min_clearance_agent_obstacle",
                  "goals_reached")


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


def _csv(rows: list[dict], fields) -> str:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(fields), extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: ("" if r.get(k) is None else r.get(k)) for k in fields})
    return buf.getvalue()


def plot_summary(summary: list[dict], out_dir: Path) -> list[Path]:
    """One small PNG per suite: success, violation rate, length ratio, median plan time and
    contacts per method. Returns the paths written (``out_dir/SUITE.png``)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .fileio import atomic_path

    panels = (("success", "success %"), ("violation_rate", "violation rate %"),
              ("length_ratio", "length / lower bound"), ("time_median_s", "median plan time s"),
              ("contacts_mean", "MuJoCo contacts"))
    out_dir.mkdir(exist_ok=True)
    paths = []
    for suite in sorted({s["suite"] for s in summary}):
        ss = [s for s in summary if s["suite"] == suite]
        names = [s["method"] for s in ss]
        fig, axes = plt.subplots(1, len(panels), figsize=(2.3 * len(panels), 2.4), dpi=80)
        for ax, (key, label) in zip(axes, panels):
            vals = [np.nan if s[key] is None else s[key] for s in ss]
            ax.bar(range(len(ss)), vals, color="C0")
            ax.set_xticks(range(len(ss)), names, rotation=60, fontsize=7)
            ax.set_title(label, fontsize=8)
            ax.tick_params(axis="y", labelsize=7)
            if key == "time_median_s" and any(v > 0 for v in vals if np.isfinite(v)):
                ax.set_yscale("log")
        fig.suptitle(suite, fontsize=9)
        fig.tight_layout()
        path = out_dir / f"{suite}.png"
        with atomic_path(path) as tmp:
            fig.savefig(tmp)
        plt.close(fig)
        paths.append(path)
    return paths


# ------------------------------------------------------------------ the run

def _preload() -> None:
    """Import the planners and the simulator once, so no plan's time includes an import."""
    import importlib

    for mod in ("planners.projection", "planners.classical.prioritized", "planners.classical.orca",
                "pdmsim.execute", "pdmsim.world"):
        try:
            importlib.import_module(mod)
        except ImportError:  # reported per row as "unavailable"
            pass


def _worker_init() -> None:
    # One thread per worker: the workers are the parallelism, and timings stay comparable.
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        os.environ[var] = "1"
    if "torch" in sys.modules:
        sys.modules["torch"].set_num_threads(1)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent handles Ctrl-C
    _preload()


def _ray_task(task: tuple) -> dict:
    """``run_one`` in a Ray worker (single-threaded by the runtime env; imports done first)."""
    _preload()
    return run_one(task)


@contextlib.contextmanager
def _executor(tasks: list[tuple], workers: int, executor: str) -> Iterator[Iterator[dict]]:
    """Yield an iterator of ``run_one(task)`` results in the order they finish.

    ``process``: this process (workers = 1) or a fork pool of ``workers`` processes;
    ``ray``: a local Ray instance with ``workers`` CPUs (started here unless one is running,
    and shut down again). On an exception (Ctrl-C) the outstanding work is cancelled.
    """
    if executor == "ray":
        try:
            import ray
        except ImportError:
            raise InputError("--executor ray: the ray package is not installed "
                             "(pip install 'pdmsim[ray]')") from None
        started = not ray.is_initialized()
        if started:
            threads = {v: "1" for v in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")}
            ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False,
                     runtime_env={"env_vars": threads})
        remote = ray.remote(num_cpus=1, max_retries=0)(_ray_task)
        pending = [remote.remote(t) for t in tasks]

        def finished():
            nonlocal pending
            while pending:
                done, pending = ray.wait(pending, num_returns=1)
                yield ray.get(done[0])
        try:
            yield finished()
        finally:
            for ref in pending:
                ray.cancel(ref, force=True)
            if started:
                ray.shutdown()
        return
    if workers == 1 or len(tasks) <= 1:
        _preload()
        yield map(run_one, tasks)
        return
    pool = mp.get_context("fork").Pool(min(workers, len(tasks)), initializer=_worker_init)
    try:
        yield pool.imap_unordered(run_one, tasks, chunksize=1)
    except BaseException:
        pool.terminate()
        raise
    else:
        pool.close()
    finally:
        pool.join()


def default_workers() -> int:
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


def run_bench(suites: list[str], methods: list[str], out_dir: str | Path, *,
              instances: int | None = None, workers: int | None = None, seed: int = 0,
              plots: bool = False, progress: bool = True, executor: str = "process") -> dict:
    """Run the benchmark (module docstring); returns the summary dict also written to disk.

    ``instances``: the first K instances of each suite (None: all). ``workers``: processes
    (None: every core this process may use; 1: in this process). ``executor``: ``process``
    (multiprocessing) or ``ray`` (a local Ray instance of ``workers`` CPUs; the optional
    extra ``pdmsim[ray]``).
    """
    if executor not in EXECUTORS:
        raise InputError(f"--executor: unknown {executor!r}; choose from {', '.join(EXECUTORS)}")
    from planners.registry import ALL_METHODS  # noqa: F401 - fails early if planners is broken

    known = known_methods()
    bad = [m for m in methods if m not in known]
    if bad or not methods:
        raise InputError(f"--methods: unknown {', '.join(bad) or '(none given)'}; choose from {', '.join(known)}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise InputError(f"--seed: must be an integer >= 0, got {seed!r}")
    if instances is not None and instances < 1:
        raise InputError(f"--instances: must be at least 1, got {instances}")
    workers = default_workers() if workers is None else workers
    if workers < 1:
        raise InputError(f"--workers: must be at least 1, got {workers}")
    loaded = [load_suite(s) for s in suites]
    if len({s.name for s in loaded}) != len(loaded):
        raise InputError("suites: two suites have the same name")
    from .dataset import instance_seed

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
                if prev is None:
                    tasks.append((s.name, k, m, instance_seed(seed, k), scn.to_dict()))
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
    from tqdm import tqdm

    unavailable: dict[str, str] = {}
    new_rows, interrupted = [], False
    t0 = time.perf_counter()
    bar = tqdm(total=len(tasks), unit="plan", disable=not progress, dynamic_ncols=True,
               desc="bench")
    try:
        with open(rows_path, "a") as fh, _executor(tasks, workers, executor) as stream:
            for row in stream:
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
        "seed": seed, "instances": instances, "workers": workers, "executor": executor,
        "rows": len(rows),
        "rows_this_run": len(new_rows), "skipped_done": skipped, "wall_time_s": round(elapsed, 2),
        "interrupted": interrupted, "unavailable": unavailable, "summary": summary,
    }
    write_text_atomic(out_dir / "rows.csv", _csv(rows, ROW_FIELDS))
    result["summary"] = [{k: _jsonable(v) for k, v in s.items()} for s in summary]
    write_json_atomic(out_dir / "summary.json", result)
    write_text_atomic(out_dir / "summary.csv", _csv(summary, SUMMARY_FIELDS))
    write_text_atomic(out_dir / "summary.md", summary_markdown(summary))
    if plots and summary:
        result["plots"] = [str(p) for p in plot_summary(summary, out_dir / "plots")]
    return result
