"""Training data the way the paper made it: generated instances solved by prioritized planning.

``build_dataset(specs, count, out)`` draws ``count`` instances of each spec (``Spec``: a
family and optionally its agent and obstacle counts, written ``FAMILY[:N[:M]]``) with
``pdmsim.generators.generate``, solves each with ``planners.classical.prioritized`` in
worker processes (all cores by default, one at least: this process only waits for them), smooths each solved plan while it stays feasible
(``planners.classical.smooth``; ``smooth=False`` keeps the planner's lattice paths), and
writes the solved ones to ``out``, one compressed npz (format ``pdmsim.dataset/1``, or
``pdmsim.dataset/2`` when an instance has boxes or moving cylinders; below), atomically. It returns a summary dict (attempted, solved, failures by reason, time, rate,
path lengths before and after smoothing, per spec); writing it anywhere is the caller's job.

Instance ``k`` of the build (numbered across the specs in order: spec ``j``'s instances are
``j * count ... (j + 1) * count - 1``) uses seed ``instance_seed(seed, k)``, a 63-bit hash of
(seed, k), for the generator and the planner alike, so the data do not depend on how the
work is scheduled; kept instances are sorted by ``k``. (The planner's and the projection's
time limits are what can make a rerun differ: an instance solved just before the limit on
an idle machine may time out on a loaded one.)

``out`` only ever receives a complete build with at least one solved instance. Ctrl-C or
SIGTERM stops the workers (a second one does not cut the saving); what was solved goes to a
new file beside ``out`` (``partial_path``: ``NAME.partial.npz``, or ``NAME.partial.1.npz`` ...
if taken, never replacing anything) and the summary says ``interrupted: true`` and names it. A build that
solved nothing writes nothing. An existing ``out`` that is not a regular file (a symlink, a
directory, a device) is refused before any work starts.

npz layout, K kept instances, padded to Nmax agents, Mmax obstacles, Hmax waypoints (float
padding is NaN, integer padding 0; ``n_agents``/``n_obstacles``/``horizon`` give the real sizes):

====================  ===================  =============================================
key                   shape                meaning
====================  ===================  =============================================
format, family        ()                   ``"pdmsim.dataset/1"`` (``/2``: with the world
                                           keys below); the family, or
                                           ``"mixed"`` when the build spans several
base_seed             ()                   the ``seed`` given to ``build_dataset``
index, seed           (K,) int64           instance number in the build, its seed
families, specs       (K,) str             each instance's family and spec (FAMILY:N:M)
n_agents, n_obstacles (K,) int64
horizon               (K,) int64           H; ``dt`` (K,) float [s]
workspace             (K, 2, 2)            [[xmin, ymin], [xmax, ymax]] [m]
trajectories          (K, Nmax, Hmax, 2)   the plan [m] (smoothed where ``smoothed``)
starts, goals         (K, Nmax, 2)         [m]
radii, vmax           (K, Nmax)            [m], [m/s]
amax                  (K, Nmax)            [m/s^2]; inf where an agent has no limit (absent
                                           in files written before the limit existed)
obstacle_centers      (K, Mmax, 2)         [m]; ``obstacle_radii`` (K, Mmax) [m]
time_s, restarts,     (K,)                 planner statistics (float, int, int)
expanded
stats_json            (K,) str             every planner statistic, as JSON
length_before,        (K,) float           total path length of the planner's plan and
length_after                               of the stored one [m]
smoothed              (K,) bool            the stored plan is the smoothed one
smooth_passes         ()  int              smoothing passes (0: smoothing was off)
====================  ===================  =============================================

The keys from ``families`` to ``smooth_passes`` (``families``, ``specs``, the lengths,
``smoothed``, ``smooth_passes``) are additions; ``load_dataset`` reads files without them.

World keys, only in a ``pdmsim.dataset/2`` file (Bmax boxes, Vmax moving cylinders, Pmax path
points, Amax = the most obstacles of all kinds in one instance; ``obstacle_centers`` /
``obstacle_radii`` / ``n_obstacles`` stay the static cylinders):

====================  ===================  =============================================
n_boxes, n_movers     (K,) int64           boxes and moving cylinders per instance
boxes                 (K, Bmax, 5)         ``[cx, cy, w, h, angle]`` [m, rad]
mover_radii           (K, Vmax)            [m]
mover_points          (K, Vmax) int64      points of each mover's path
mover_paths           (K, Vmax, Pmax, 3)   ``[t, x, y]`` [s, m], piecewise linear
obstacle_ids          (K, Amax) int64      each obstacle's index in the scenario file,
                                           cylinders, then boxes, then movers
                                           (``Scenario.obstacle_ids``)
====================  ===================  =============================================
"""
from __future__ import annotations

import json
import multiprocessing as mp
import os
import signal
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import InputError
from .fileio import atomic_path, check_output_path
from .interrupts import stop_on_signal
from .dataset_file import FORMAT, FORMAT_WORLDS, Instance, load_dataset, npz_arrays, save_npz  # noqa: F401  (the file's format)

DEFAULT_TIME_LIMIT = 30.0  # seconds per instance (the planner)
MAX_TIME_LIMIT = 3600.0  # seconds per instance
MAX_COUNT = 1_000_000  # instances per spec (about 12 h of obstacle-dense maps on 2 cores)
MAX_SEED = 2**63 - 1
MAX_WORKERS = 256


def instance_seed(base_seed: int, index: int) -> int:
    """A 63-bit seed for instance ``index`` of a build with ``base_seed`` (independent streams)."""
    state = np.random.SeedSequence([int(base_seed), int(index)]).generate_state(1, np.uint64)[0]
    return int(state >> np.uint64(1))


@dataclass(frozen=True)
class Spec:
    """What to generate: a family and its agent / obstacle counts (None: the family's default)."""

    family: str
    n_agents: int | None = None
    n_obstacles: int | None = None

    def __str__(self) -> str:
        parts = [self.family]
        if self.n_agents is not None or self.n_obstacles is not None:
            parts.append("" if self.n_agents is None else str(self.n_agents))
        if self.n_obstacles is not None:
            parts.append(str(self.n_obstacles))
        return ":".join(parts)


def parse_spec(text: str) -> Spec:
    """``FAMILY[:N[:M]]`` -> Spec; an empty N means the family's default (``agent-dense::0``)."""
    from .generators import FAMILIES

    parts = str(text).split(":")
    if len(parts) > 3 or parts[0] not in FAMILIES:
        raise InputError(f"spec {text!r}: expected FAMILY[:AGENTS[:OBSTACLES]] with FAMILY one of "
                         f"{', '.join(FAMILIES)}")
    counts = []
    for name, value in zip(("agents", "obstacles"), parts[1:]):
        if value == "":
            counts.append(None)
            continue
        try:
            counts.append(int(value))
        except ValueError:
            raise InputError(f"spec {text!r}: {name}: expected an integer, got {value!r}") from None
    counts += [None] * (2 - len(counts))
    return Spec(parts[0], *counts)


# ------------------------------------------------------------------ one instance

def _solve(task: tuple) -> dict:
    """Generate, solve and smooth one instance (runs in a worker). Returns a plain dict."""
    from planners.classical.prioritized import plan_prioritized

    from .constraints import path_length
    from .generators import generate

    spec, index, seed, time_limit, margin, smooth = task
    t0 = time.perf_counter()
    base = {"index": index, "seed": seed, "spec": str(spec), "solved": False}
    try:
        scn = generate(spec.family, seed=seed, n_agents=spec.n_agents, n_obstacles=spec.n_obstacles)
    except InputError as err:
        return {**base, "reason": f"generator: {err}", "time_s": time.perf_counter() - t0}
    res = plan_prioritized(scn, seed=seed, time_limit=time_limit, margin=margin)
    out = {**base, "solved": res.solved, "stats": res.stats, "reason": res.stats.get("reason", "")}
    if res.solved:
        X = res.trajectories
        length = float(path_length(X))
        out.update(scenario=scn, trajectories=X, length_before=length, length_after=length,
                   smoothed=False, smooth_reason="off")
        if smooth:
            from planners.classical.smooth import smooth_plan

            sm = smooth_plan(scn, X, margin=margin)
            out.update(trajectories=sm.trajectories, length_after=sm.length_after,
                       smoothed=sm.smoothed, smooth_reason=sm.reason, smooth_time_s=sm.time_s)
    out["time_s"] = time.perf_counter() - t0
    return out


def _worker_init() -> None:
    # Workers leave Ctrl-C to the parent, which terminates them (SIGTERM, default action)
    # and saves what is done.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


# ------------------------------------------------------------------ checks before the work

def _integer(x, name: str, lo: int, hi: int) -> int:
    if isinstance(x, bool) or not isinstance(x, (int, np.integer)) or not lo <= x <= hi:
        raise InputError(f"{name}: must be an integer from {lo} to {hi}, got {x!r}")
    return int(x)


def _normalise_specs(specs, n_agents, n_obstacles) -> list[Spec]:
    items = [specs] if isinstance(specs, (str, Spec)) else list(specs)
    if not items:
        raise InputError("specs: give at least one FAMILY[:AGENTS[:OBSTACLES]]")
    out = []
    for s in items:
        s = s if isinstance(s, Spec) else parse_spec(s)
        s = Spec(s.family, n_agents if s.n_agents is None else s.n_agents,
                 n_obstacles if s.n_obstacles is None else s.n_obstacles)
        if s in out:
            raise InputError(f"spec {s}: given twice; use a larger count instead")
        out.append(s)
    return out


def _probe(spec: Spec, seed: int) -> None:
    """Refuse a spec whose counts the generator rejects (its message names the field)."""
    from .generators import generate

    try:
        generate(spec.family, seed=seed, n_agents=spec.n_agents, n_obstacles=spec.n_obstacles)
    except InputError as err:
        field = str(err).split(":")[0]
        if field in ("n_agents", "n_obstacles", "seed"):  # named as the spec writes them
            raise InputError(f"spec {spec}: {field.removeprefix('n_')}{str(err)[len(field):]}") from None
        return  # any other refusal (no solvable draw for this seed) is one failed instance, not bad input


# ------------------------------------------------------------------ the build

def build_dataset(specs, count: int, out: str | Path, *, seed: int = 0,
                  workers: int | None = None, n_agents: int | None = None,
                  n_obstacles: int | None = None, time_limit: float = DEFAULT_TIME_LIMIT,
                  margin: float | None = None, smooth: bool = True, progress: bool = True) -> dict:
    """Build the dataset described in the module docstring; returns the summary dict.

    ``specs``: a family name, a ``FAMILY[:N[:M]]`` string, a ``Spec``, or a list of them;
    ``n_agents`` / ``n_obstacles`` fill in the counts a spec leaves open. ``count``:
    instances per spec. ``workers``: worker processes (None: every core this process may use;
    the solving never runs in this process, see ``_build``). ``time_limit`` [s] per instance
    for the planner; ``margin`` [m] as ``plan_prioritized`` (None: the tracker's bound), kept
    by the smoothing too.
    ``progress`` shows a tqdm bar (solved count, ETA) on stderr. Bad arguments raise
    ``InputError`` before anything runs or is written.
    """
    specs = _normalise_specs(specs, n_agents, n_obstacles)
    count = _integer(count, "count", 1, MAX_COUNT)
    seed = _integer(seed, "seed", 0, MAX_SEED)
    if workers is None:
        workers = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
    workers = _integer(workers, "workers", 1, MAX_WORKERS)
    if isinstance(time_limit, bool) or not isinstance(time_limit, (int, float)) \
            or not (0 < time_limit <= MAX_TIME_LIMIT):
        raise InputError(f"time_limit: must be a number of seconds above 0 and at most "
                         f"{MAX_TIME_LIMIT:g}, got {time_limit!r}")
    out = check_output_path(out)  # before the build: a missing folder or a device fails now
    if out.suffix != ".npz":
        raise InputError(f"output: {out}: expected a .npz file name")
    for j, spec in enumerate(specs):
        _probe(spec, instance_seed(seed, j * count))

    return _build(specs, count, out, seed, workers, float(time_limit), margin, bool(smooth), progress)


def _build(specs, count, out, seed, workers, time_limit, margin, smooth, progress) -> dict:
    from tqdm import tqdm

    from planners.classical.smooth import DEFAULT_PASSES

    tasks = [(spec, j * count + k, instance_seed(seed, j * count + k), time_limit, margin, smooth)
             for j, spec in enumerate(specs) for k in range(count)]
    workers = min(workers, len(tasks))
    results: dict[int, dict] = {}
    t0 = time.perf_counter()
    bar = tqdm(total=len(tasks), unit="inst", disable=not progress, dynamic_ncols=True)

    def take(r: dict) -> None:
        results[r["index"]] = r
        bar.update(1)
        bar.set_postfix(solved=sum(x["solved"] for x in results.values()), refresh=False)

    # The solving runs in worker processes even for one worker: this process only waits for
    # them, so a Ctrl-C or SIGTERM always reaches it (a solver in this process could swallow
    # it, as CasADi's IPOPT does), and a signal while the workers start or while the partial
    # file is written is recorded, not lost and not cutting the write (interrupts.Stop).
    written = None
    with stop_on_signal() as stop:
        pool = mp.get_context("fork").Pool(workers, initializer=_worker_init)
        finished = False
        try:
            stop.drain(pool.imap_unordered(_solve, tasks, chunksize=1), take)
            finished = not stop.stopped
        finally:
            bar.close()
            if finished:
                pool.close()
            else:
                pool.terminate()
            pool.join()
        elapsed = time.perf_counter() - t0
        interrupted = stop.stopped
        kept = [results[k] for k in sorted(results) if results[k]["solved"]]
        passes = DEFAULT_PASSES if smooth else 0
        if kept and interrupted:
            written = _write_new(partial_path(out), specs, seed, kept, passes)
    if kept and not interrupted:  # from here a signal stops the command before out is committed
        write_npz(out, specs, seed, kept, passes)
        written = out
    return _summary(specs, count, out, written, seed, results, kept, interrupted, workers,
                    time_limit, smooth, elapsed)


def partial_path(out: str | Path) -> Path:
    """Where an interrupted build of ``out`` goes first: ``NAME.partial.npz`` beside it."""
    out = Path(out)
    return out.with_name(f"{out.stem}.partial.npz")


def _write_new(first: Path, specs, seed, kept, passes) -> Path:
    """Write the npz to ``first`` or, if that name is taken, NAME.partial.1.npz, ...;
    never replacing a file (a hard link of the finished temporary file claims the name)."""
    fd, tmp = tempfile.mkstemp(prefix=f".{first.stem}.", suffix=".npz", dir=first.parent)
    os.close(fd)
    try:
        # Written in place: the private temporary is published by a hard link, not a rename,
        # so it must not go through atomic_path (whose rename a running command defers).
        save_npz(tmp, npz_arrays(_normalise_specs(specs, None, None), seed, kept, passes))
        for n in range(1000):
            target = first if n == 0 else first.with_name(f"{first.stem}.{n}.npz")
            try:
                os.link(tmp, target)
                return target
            except FileExistsError:
                continue
        raise InputError(f"output: {first}: no free name for the partial file")
    finally:
        os.unlink(tmp)


def _summary(specs, count, out, written, seed, results, kept, interrupted, workers, time_limit,
             smooth, elapsed) -> dict:
    def reasons(rs, key, ok):
        d: dict[str, int] = {}
        for r in rs:
            if not ok(r):
                k = r[key].split(" (")[0]
                d[k] = d.get(k, 0) + 1
        return d

    def lengths(rs):
        return {"smoothed": sum(r["smoothed"] for r in rs),
                "length_before_m": round(sum(r["length_before"] for r in rs), 4),
                "length_after_m": round(sum(r["length_after"] for r in rs), 4)}

    per_spec = []
    for spec in specs:
        rs = [r for r in results.values() if r["spec"] == str(spec)]
        ks = [r for r in kept if r["spec"] == str(spec)]
        per_spec.append({"spec": str(spec), "attempted": len(rs), "solved": len(ks), **lengths(ks)})
    families = sorted({s.family for s in specs})
    smooth_times = [r["smooth_time_s"] for r in kept if "smooth_time_s" in r]
    return {
        "format": FORMAT_WORLDS if any(r["scenario"].n_boxes or r["scenario"].n_movers for r in kept)
        else FORMAT, "family": families[0] if len(families) == 1 else "mixed",
        "specs": per_spec, "file": None if written is None else str(written),
        "output": str(out), "partial": bool(interrupted and written is not None),
        "base_seed": int(seed), "requested": int(count) * len(specs), "attempted": len(results),
        "solved": len(kept), "solved_fraction": len(kept) / len(results) if results else 0.0,
        "interrupted": interrupted, "workers": workers, "time_limit_s": float(time_limit),
        "time_s": round(elapsed, 3),
        "instances_per_hour": round(3600.0 * len(results) / elapsed, 1) if elapsed > 0 else None,
        "median_plan_time_s": (float(np.median([r["time_s"] for r in results.values()]))
                               if results else None),
        "failures": reasons(results.values(), "reason", lambda r: r["solved"]),
        "smoothing": {"on": smooth, **lengths(kept),
                      "refused": reasons(kept, "smooth_reason", lambda r: r["smoothed"]) if smooth else {},
                      "median_time_s": float(np.median(smooth_times)) if smooth_times else None},
    }


def write_npz(out: str | Path, specs, base_seed: int, kept: list[dict], smooth_passes: int = 0) -> None:
    """Write kept results atomically: dicts with scenario, trajectories, index, seed, stats
    and optionally spec, length_before, length_after, smoothed. ``specs``: the build's Specs
    (or one family name)."""
    arr = npz_arrays(_normalise_specs(specs, None, None), base_seed, kept, smooth_passes)
    with atomic_path(out) as tmp:
        save_npz(tmp, arr)
