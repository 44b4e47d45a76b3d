"""``pdmsim plan``: plan a scenario with a method of the planner registry and write the plan."""
from __future__ import annotations

import sys

from pdmsim.errors import InputError

from . import common

NAME = "plan"
HELP = "plan trajectories for a scenario"
EXITS_AT_ONCE = True  # pdmsim.cli: no interpreter teardown after the plan is written
MAX_SAMPLES = 1024  # joint samples in one batch
MAX_LEVELS = 10_000  # noise levels, and Langevin steps per level
MAX_SIGMA = 100.0  # the largest noise level, unit coordinates (the workspace spans [-1, 1])


class _SamplerDefault:
    """A ``SamplerOptions`` field's default, read only when --help is printed (the sampler
    imports torch, which takes seconds that no other use of the parser should pay)."""

    def __init__(self, field: str):
        self.field = field

    def __str__(self) -> str:
        from planners.diffusion.sample import SamplerOptions

        v = getattr(SamplerOptions, self.field)
        if self.field == "projected_levels" and v is None:
            return "all"
        if self.field == "sigma_max" and v is None:
            return "the checkpoint's"
        return str(v)


def add_sampler_arguments(p) -> None:
    """The diffusion samplers' options (pdm, dm, gdm), as ``SamplerOptions`` fields; unset
    flags keep the sampler's defaults, which --help shows."""
    g = p.add_argument_group("diffusion samplers (pdm, dm, gdm)")

    def add(flag, field, help, **kw):
        action = g.add_argument(flag, dest=field, default=None,
                                help=help + " (default: %(sampler_default)s)", **kw)
        action.sampler_default = _SamplerDefault(field)

    g.add_argument("--checkpoint", default=None, metavar="CKPT",
                   help="model checkpoint (default: the shipped assets/checkpoints/pdm-default.pt)")
    from planners.projection.api import METHODS

    add("--projection", "projection", "pdm: projection method inside the loop", choices=METHODS)
    add("--samples", "samples", "K joint samples in one batch; the shortest feasible is kept",
        type=common.int_in(1, MAX_SAMPLES, "samples"), metavar="K")
    add("--levels", "levels", "number of noise levels", type=common.int_in(1, MAX_LEVELS, "levels"),
        metavar="L")
    add("--steps-per-level", "steps_per_level", "Langevin steps M per noise level",
        type=common.int_in(1, MAX_LEVELS, "steps per level"), metavar="M")
    add("--step-size", "step_size", "Langevin step alpha_i / sigma_i^2, in (0, 1)",
        type=common.float_in(0.0, 1.0, "step size", open_lo=True), metavar="A")
    add("--projected-levels", "projected_levels",
        "pdm: project the steps of the last this many levels, or 'all' (Algorithm 1)",
        metavar="P|all")
    add("--sigma-max", "sigma_max", f"largest noise level, unit coordinates, at most {MAX_SIGMA:g}",
        type=common.float_in(0.0, MAX_SIGMA, "sigma max", open_lo=True), metavar="SIGMA")
    add("--device", "device", "where the network runs: auto (a CUDA GPU when torch sees one, else the CPU), "
        "cpu or cuda", choices=("auto", "cpu", "cuda"))


def sampler_options(a) -> dict:
    """The sampler options given on the command line, as SamplerOptions fields."""
    from planners.registry import SAMPLER_OPTIONS

    opts = {f: getattr(a, f) for f in SAMPLER_OPTIONS if getattr(a, f, None) is not None}
    if "projected_levels" in opts:
        v = opts["projected_levels"]
        if v == "all":
            opts["projected_levels"] = None
        else:
            try:
                opts["projected_levels"] = int(v)
            except ValueError:
                raise InputError(f"--projected-levels: expected an integer or 'all', got {v!r}") from None
            if not 0 <= opts["projected_levels"] <= MAX_LEVELS:
                raise InputError(f"--projected-levels: expected 0 to {MAX_LEVELS} or 'all', got {v}")
    if "checkpoint" in opts:
        from pdmsim.fileio import check_input_file

        check_input_file(opts["checkpoint"], "--checkpoint")
    return opts


def add_arguments(p) -> None:
    from planners.registry import PROJECTION_TIME_LIMIT_S, TIME_LIMIT_S, planners
    from planners.projection.api import QP_SOLVERS

    p.description = ("Plan trajectories for a scenario and write the plan. "
                     "Exit 1 (the plan still written) when the plan is infeasible.")
    p.add_argument("scenario", metavar="SCENARIO", help="scenario file (.json)")
    table = "; ".join(f"{q.name}: {q.description}" for q in planners())
    p.add_argument("--method", required=True, choices=[q.name for q in planners()], metavar="METHOD",
                   help=f"{table}. pdm, dm and gdm need a trained checkpoint (the shipped one "
                        "unless --checkpoint names another)")
    p.add_argument("--seed", type=common.seed, default=0, help="random seed (default: 0)")
    p.add_argument("--time-limit", type=common.time_limit, default=None, metavar="S",
                   help=f"seconds the whole command may take, a hard stop counted from its start "
                        f"(reading the scenario and loading the planner and its model included; "
                        f"default: {TIME_LIMIT_S:g}, for pdm, dm and gdm {PROJECTION_TIME_LIMIT_S:g}). "
                        f"The planner stops early enough for the check and the writing of the plan "
                        f"to end within it; only the step running at the stop (one Newton step, one "
                        f"robot's search, one network call) runs past it. Cut by it, pdm writes its "
                        f"last projection's plan, scp and project* the best found by then, dm, gdm "
                        f"and pp nothing, and it says so (timed_out; docs/formats.md, \"Time "
                        f"limits\"); straight and orca take none")
    p.add_argument("--qp-solver", choices=QP_SOLVERS, default=None,
                   help="inner QP solver of --method scp: clarabel (default) or proxqp (the paper's; "
                        "its sparse solver can hang on a QP, and the plan then ends at --time-limit)")
    common.out_option(p, "plan file to write (.json)")
    common.progress_option(p)
    add_sampler_arguments(p)
    common.examples(p, "pdmsim generate obstacle-dense --seed 3 -o scenario.json",
                    "pdmsim plan scenario.json --method pp -o plan.json",
                    "pdmsim plan scenario.json --method pdm --seed 1 -o pdm.json",
                    "pdmsim plan scenario.json --method straight -o straight.json   "
                    "# exit 1: written, infeasible")


def run(a) -> int:
    from planners.registry import plan

    from pdmsim.constraints import check
    from pdmsim.plan import Plan, save_plan
    from pdmsim.progress import spinner
    from pdmsim.scenario import load_scenario

    common.output(a.out, a.scenario)
    if a.qp_solver is not None and a.method != "scp":
        raise InputError(f"--qp-solver: only for --method scp, not {a.method}")
    from planners.registry import entry

    options = {k: v for k, v in (("time_limit", a.time_limit), ("qp_solver", a.qp_solver))
               if v is not None}
    options.update(sampler_options(a))
    scn = load_scenario(a.scenario)
    timed = "time_limit" in entry(a.method).options
    with spinner(f"plan ({a.method})", enabled=not a.no_progress):
        out = plan(a.method, scn, seed=a.seed, started=common.started(a),
                   keep_s=common.after_plan_seconds(scn) if timed else 0.0, **options)
    if out.trajectories is None:
        why = out.info.get("reason")
        print(f"pdmsim plan: {a.method} found no feasible plan for {a.scenario}"
              f"{f' ({why})' if why else ''}; nothing written", file=sys.stderr)
        return 1
    common.require_finite(out.trajectories, f"planner {a.method}")
    report = check(scn, out.trajectories)
    info = {**out.info, "feasible": report.feasible}
    save_plan(Plan(scn.name, a.method, scn.dt, out.trajectories, info), a.out)
    print(f"wrote {a.out}: {a.method}, path length {report.path_length:.4f} m, "
          f"{'feasible' if report.feasible else 'INFEASIBLE'}")
    if out.info.get("timed_out"):
        from planners.registry import DIFFUSION_METHODS

        print("stopped at the time limit: the plan written is "
              + ("the last projection's" if a.method in DIFFUSION_METHODS else "the best found by then"))
    return 0 if report.feasible else 1
