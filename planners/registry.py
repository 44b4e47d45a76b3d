"""Planners by name: the one table that the command, the benchmark, the demo and the scripts read.

``plan(name, scenario, seed, **options) -> PlanOutcome``. Each entry (:class:`Planner`) says
what the method is in one line, which options it takes, whether it needs a trained checkpoint,
and where the demo and the benchmark use it. Entries are collected by :func:`register`, and
each imports its planner lazily, so a slow or heavy planner costs nothing until used.
A planner returns positions (N, H, 2) [m], or ``None`` when it found nothing it would vouch for.

A time limit is a hard stop of the whole call (``planners.stop``): ``plan`` turns it into a
deadline, counted from the caller's clock (``started``), and each method is handed a stop
earlier by the referee checks it still runs once it has stopped; a call the stop cut says
``timed_out`` in its ``info``.
"""
from __future__ import annotations

import importlib
import time
from dataclasses import dataclass
from typing import Callable

from pdmsim.errors import InputError
from pdmsim.obstacle_kinds import require_obstacle_kinds
from pdmsim.scenario import Scenario
from planners.outcome import PlanOutcome
from planners.stop import before, deadline_of, repair_stop

TIME_LIMIT_S = 60.0  # per plan: a planner that needs longer reports failure
PROJECTION_TIME_LIMIT_S = 30.0  # pdm, dm, gdm: the hard stop of the whole sampling call

# Options of the diffusion samplers: the fields of planners.diffusion.sample.SamplerOptions
# that the command exposes (docs/diffusion-sampling.md measures their defaults).
SAMPLER_OPTIONS = ("checkpoint", "projection", "samples", "levels", "steps_per_level", "step_size",
                   "projected_levels", "sigma_max", "device")


@dataclass(frozen=True)
class Planner:
    """One method of the table.

    name: what ``--method`` takes. description: one line for --help. options: the keyword
    options ``plan`` accepts (``time_limit`` [s] for every planner that has one: ``plan``
    hands ``run`` the absolute ``deadline`` it sets, with ``time_limit`` for the record);
    time_limit_s: the default limit [s]. needs_checkpoint: the
    method samples a trained model (the shipped one unless told). module: imported to tell
    whether the method can run here (None: always). demo_rank: the demo tries the methods
    with a rank, lowest first, and keeps the first feasible plan (None: not tried).
    bench_default: in the benchmark's default method list. boxes, movers: the method handles
    box obstacles / moving cylinders; ``plan`` refuses a scenario with a kind it does not
    (``pdmsim.obstacle_kinds.require_obstacle_kinds``: exit 2). run: ``(scn, seed, **options)``,
    with ``deadline`` (a ``time.perf_counter()`` value) where the method has a time limit.
    """

    name: str
    description: str
    run: Callable[..., PlanOutcome]
    options: tuple[str, ...] = ("time_limit",)
    time_limit_s: float = TIME_LIMIT_S
    needs_checkpoint: bool = False
    module: str | None = None
    demo_rank: int | None = None
    bench_default: bool = False
    boxes: bool = False
    movers: bool = False


_TABLE: dict[str, Planner] = {}


def register(name: str, description: str, **fields) -> Callable:
    """Decorator: add ``fn`` to the table as method ``name`` (fields as :class:`Planner`'s)."""
    def add(fn: Callable[..., PlanOutcome]) -> Callable[..., PlanOutcome]:
        if name in _TABLE:
            raise ValueError(f"planner {name!r} registered twice")
        _TABLE[name] = Planner(name, description, fn, **fields)
        return fn
    return add


# ------------------------------------------------------------------ the methods
# Registration order is the order in which --help, the benchmark and its tables list them.


def _cut(name: str) -> PlanOutcome:
    """The outcome of a method whose stop had passed before it began."""
    return PlanOutcome(None, {"reason": f"time limit reached before {name} began", "timed_out": True})


def _diffusion(name: str) -> Callable[..., PlanOutcome]:
    """The sampler ``name`` (``planners.diffusion.sample``) until ``deadline``; ``options``
    are fields of its ``SamplerOptions`` (``SAMPLER_OPTIONS`` and ``time_limit``)."""
    def run(scn: Scenario, seed: int, deadline: float, **options) -> PlanOutcome:
        from planners.diffusion.sample import SamplerOptions, plan_diffusion

        try:
            opt = SamplerOptions(**options)
        except TypeError as err:
            raise InputError(f"--method {name}: {err}") from None
        return plan_diffusion(name, scn, seed=seed, options=opt, deadline=deadline)
    return run


_DIFFUSION = dict(options=("time_limit",) + SAMPLER_OPTIONS, time_limit_s=PROJECTION_TIME_LIMIT_S,
                  needs_checkpoint=True,
                  module="planners.diffusion.sample", bench_default=True, boxes=True, movers=True)
register("pdm", "projected diffusion: the model's samples projected onto the feasible set "
         "(the paper's method)", demo_rank=0, **_DIFFUSION)(_diffusion("pdm"))
register("dm", "diffusion with only start and goal imposed (the unconstrained baseline)",
         **_DIFFUSION)(_diffusion("dm"))
register("gdm", "diffusion guided by collision, obstacle and speed penalties", **_DIFFUSION)(
    _diffusion("gdm"))


@register("pp", "prioritized planning on a timed roadmap (the reliable choice)",
          module="planners.classical.prioritized", demo_rank=1, bench_default=True,
          boxes=True, movers=True)
def _pp(scn: Scenario, seed: int, deadline: float, time_limit: float = TIME_LIMIT_S) -> PlanOutcome:
    from planners.classical.prioritized import plan_prioritized

    stop = before(deadline, scn, 1)  # after its last search pp checks the assembled plan once
    left = stop - time.perf_counter()
    if left <= 0:
        return _cut("pp")
    res = plan_prioritized(scn, seed=seed, time_limit=left)
    info = dict(res.stats)
    if not res.solved and time.perf_counter() >= stop:
        info["timed_out"] = True
    return PlanOutcome(res.trajectories if res.solved else None, info)


def _projected(res) -> PlanOutcome:
    """A repair's result (``planners.repair``) as the outcome of a projecting method."""
    info = {"certificate": res.certificate.to_dict()}
    if res.timed_out:
        info["timed_out"] = True
    return PlanOutcome(res.positions, info)


@register("scp", "the straight line projected by sequential convex programming",
          options=("time_limit", "qp_solver"), module="planners.projection", demo_rank=2,
          boxes=True, movers=True)
def _scp(scn: Scenario, seed: int, deadline: float, time_limit: float = TIME_LIMIT_S,
         qp_solver: str = "clarabel") -> PlanOutcome:
    from planners.repair import RepairPolicy, repair

    # re-routed starts where the projection stalls in a cylinder cluster, no prioritized plan
    res = repair(scn, scn.straight_line(), method="scp", seed=seed, qp_solver=qp_solver,
                 deadline=repair_stop(deadline, scn), policy=RepairPolicy(prioritized=False))
    return _projected(res)


@register("project", "the straight line projected with the default projection and the "
          "tracker's margins", module="planners.projection", bench_default=True,
          boxes=True, movers=True)
def _project(scn: Scenario, seed: int, deadline: float, time_limit: float = TIME_LIMIT_S) -> PlanOutcome:
    from planners.repair import repair

    # as ``pdmsim project``
    res = repair(scn, scn.straight_line(), seed=seed, deadline=repair_stop(deadline, scn))
    return _projected(res)


def _project_with(method: str) -> Callable[..., PlanOutcome]:
    """``project`` with the projection method ``method`` in place of the default."""

    def run(scn: Scenario, seed: int, deadline: float, time_limit: float = TIME_LIMIT_S) -> PlanOutcome:
        from planners.repair import repair

        res = repair(scn, scn.straight_line(), method=method, seed=seed,
                     deadline=repair_stop(deadline, scn))
        return _projected(res)
    return run


for _m in ("newton", "alm", "ipopt"):  # every projection method on the benchmark's rows; scp is above
    register(f"project-{_m}", f"as project, with the projection method {_m}", module="planners.projection",
             boxes=True, movers=True)(_project_with(_m))


@register("orca", "ORCA reciprocal collision avoidance (RVO2), a reactive baseline",
          options=(), module="pyrvo", bench_default=True)
def _orca(scn: Scenario, seed: int) -> PlanOutcome:
    from planners.classical.orca import plan_orca

    res = plan_orca(scn, seed=seed)
    return PlanOutcome(res.trajectories, dict(res.stats))


@register("straight", "the straight line at constant speed (a baseline that collides)",
          options=(), demo_rank=3, bench_default=True, boxes=True, movers=True)  # ignores every kind alike
def _straight(scn: Scenario, seed: int) -> PlanOutcome:
    return PlanOutcome(scn.straight_line(), {})


# ------------------------------------------------------------------ reading the table

ALL_METHODS: tuple[str, ...] = tuple(_TABLE)
DIFFUSION_METHODS: tuple[str, ...] = tuple(n for n, p in _TABLE.items() if p.needs_checkpoint)


def entry(name: str) -> Planner:
    """The table's entry for ``name``; an ``InputError`` listing the methods if there is none."""
    try:
        return _TABLE[name]
    except KeyError:
        raise InputError(f"--method: unknown method {name!r}; choose from {', '.join(ALL_METHODS)}") from None


def planners() -> tuple[Planner, ...]:
    """Every entry, in registration order."""
    return tuple(_TABLE.values())


def demo_methods() -> tuple[str, ...]:
    """The methods the demo tries, best first."""
    ranked = sorted((p.demo_rank, p.name) for p in _TABLE.values() if p.demo_rank is not None)
    return tuple(name for _, name in ranked)


def bench_methods() -> tuple[str, ...]:
    """The benchmark's default methods."""
    return tuple(p.name for p in _TABLE.values() if p.bench_default)


def available(name: str) -> bool:
    """Whether ``name`` can run in this checkout: its module imports and, for a method that
    needs a checkpoint, the shipped one is present."""
    p = _TABLE.get(name)
    if p is None:
        return False
    if p.module is not None:
        try:
            importlib.import_module(p.module)
        except ImportError:
            return False
    if p.needs_checkpoint:
        from planners.diffusion.checkpoint import DEFAULT_CHECKPOINT

        return DEFAULT_CHECKPOINT.is_file()
    return True


def handles(name: str, scn: Scenario) -> bool:
    """Whether method ``name`` handles every kind of obstacle in ``scn`` (``plan`` refuses it
    otherwise)."""
    p = entry(name)
    return (p.boxes or not scn.n_boxes) and (p.movers or not scn.n_movers)


_FLAGS = {"time_limit": "--time-limit", "qp_solver": "--qp-solver"}


def plan(name: str, scn: Scenario, seed: int = 0, *, started: float | None = None, keep_s: float = 0.0,
         **options) -> PlanOutcome:
    """Run planner ``name``; ``info`` gains ``seed`` and ``time_s`` (this call's duration).

    ``options`` (given only where set) must be among the entry's: ``time_limit`` [s] (default
    ``TIME_LIMIT_S``; for the diffusion samplers ``PROJECTION_TIME_LIMIT_S``), the hard stop
    of the whole call, ``qp_solver`` ("proxqp" or "clarabel") for ``scp``, the samplers'
    ``SAMPLER_OPTIONS``. A method that has no time limit (``straight``, ``orca``) ignores
    ``time_limit``. ``started``: the ``time.perf_counter()`` value from which the limit counts
    (None: now; ``pdmsim plan`` passes the command's start, so reading the scenario and
    importing the planner count too); ``keep_s``: seconds the caller keeps for its own work
    after this call (``pdmsim plan``: its check and the writing of the plan), by which the
    planner's stop comes earlier.
    """
    p = entry(name)
    if "time_limit" not in p.options:
        options.pop("time_limit", None)
    extra = [k for k in options if k not in p.options]
    if extra:
        if all(k in SAMPLER_OPTIONS for k in extra):
            raise InputError(f"--method {name}: takes no sampler options ({', '.join(sorted(extra))}); "
                             f"they are for {', '.join(DIFFUSION_METHODS)}")
        flag = _FLAGS.get(extra[0], extra[0])
        users = [q.name for q in _TABLE.values() if extra[0] in q.options]
        raise InputError(f"{flag}: only for --method {', '.join(users) or '(none)'}, not {name}")
    require_obstacle_kinds(scn, name, boxes=p.boxes, movers=p.movers)
    t0 = time.perf_counter()
    if "time_limit" in p.options:
        options.setdefault("time_limit", p.time_limit_s)
        options["deadline"] = deadline_of(options["time_limit"], started) - float(keep_s)
    out = p.run(scn, seed, **options)
    out.info = {"seed": seed, "time_s": round(time.perf_counter() - t0, 4), **out.info}
    return out
