"""The ``pdmsim`` command: one entry point, subcommands as DESIGN.md lists them.

Exit status, the same for every subcommand: 0 success; 1 the plan is infeasible, made
contact, missed a goal or was not followed within the tracker's bound; 2 bad input or usage (one line on stderr naming the file, agent
or field; no traceback, no output written); 3 an internal error (one line naming what
failed; ``--debug`` or ``PDMSIM_DEBUG=1`` prints the traceback). Ctrl-C and SIGTERM stop
the command with no output written (130, 143).

Outputs go only to the paths given. They are written to temporary files and renamed when
the command has finished, its summary included (:func:`pdmsim.fileio.deferred_commits`).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import signal
import sys
from pathlib import Path

from .errors import InputError

DEBUG_ENV = "PDMSIM_DEBUG"
MAX_SEED = 2**63 - 1
MAX_TIME_LIMIT_S = 86_400.0
MAX_VIDEO_SIZE = (1920, 1080)  # the world's off-screen framebuffer (pdmsim/world.py)
MIN_VIDEO_SIZE = 16
SHOWN_PROBLEMS = 10  # check lists this many problems, then "...and K more"


class _Parser(argparse.ArgumentParser):
    """argparse that reports usage errors on one line (exit 2) instead of a usage block."""

    def error(self, message):
        raise InputError(f"{self.prog}: {message}")


class _Terminated(KeyboardInterrupt):
    """SIGTERM, handled as Ctrl-C is."""


# --------------------------------------------------------------- option types


def _int_in(lo: int, hi: int, what: str):
    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if not lo <= v <= hi:
            raise argparse.ArgumentTypeError(f"{what} must be between {lo} and {hi}, got {v}")
        return v
    parse.__name__ = what
    return parse


def _float_in(lo: float, hi: float, what: str, open_lo: bool = False):
    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
        if not (math.isfinite(v) and (v > lo if open_lo else v >= lo) and v <= hi):
            raise argparse.ArgumentTypeError(
                f"{what} must be {'>' if open_lo else '>='} {lo:g} and <= {hi:g}, got {text}")
        return v
    parse.__name__ = what
    return parse


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT such as 640x480, got {text!r}") from None
    (wmax, hmax), lo = MAX_VIDEO_SIZE, MIN_VIDEO_SIZE
    if not (lo <= w <= wmax and lo <= h <= hmax):
        raise argparse.ArgumentTypeError(f"size must be between {lo}x{lo} and {wmax}x{hmax}, got {text}")
    return w, h


_seed = _int_in(0, MAX_SEED, "seed")
_count = _int_in(0, 100_000, "count")
_time_limit = _float_in(0.0, MAX_TIME_LIMIT_S, "time limit", open_lo=True)
_margin = _float_in(0.0, 1e3, "margin")


# --------------------------------------------------------------- the parser


def _version() -> str:
    from . import __version__

    return __version__


def build_parser(with_train: bool = True) -> argparse.ArgumentParser:
    from planners.registry import ALL_METHODS, TIME_LIMIT_S
    from planners.projection.api import DEFAULT_TIME_LIMIT, METHODS as PROJECTION_METHODS, QP_SOLVERS

    from .generators import FAMILIES

    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--debug", action="store_true", default=argparse.SUPPRESS,
                        help=f"print the traceback of an internal error (or set {DEBUG_ENV}=1)")

    ap = _Parser(prog="pdmsim", parents=[common],
                 description="Plan collision-free trajectories for teams of disc robots and prove "
                             "them in MuJoCo.",
                 epilog="Exit status: 0 success; 1 the plan is infeasible, made contact or missed a "
                        "goal; 2 bad input or usage; 3 an internal error. `pdmsim COMMAND --help` "
                        "describes each command.")
    ap.add_argument("--version", action="version", version=f"pdmsim {_version()}")
    sub = ap.add_subparsers(dest="command", required=True, parser_class=_Parser, metavar="COMMAND")
    families = ", ".join(FAMILIES)

    def out_option(p, what):
        p.add_argument("-o", "--out", required=True, metavar="FILE",
                       help=f"{what} (required; its folder must exist; written when the command "
                            "has finished)")

    p = sub.add_parser("generate", parents=[common], help="generate a scenario of a family",
                       description=f"Generate a seeded, solvable scenario. Families: {families}.")
    p.add_argument("family", metavar="FAMILY", help=f"one of: {families}")
    p.add_argument("--seed", type=_seed, default=0, help="random seed (default: 0)")
    p.add_argument("--agents", type=_count, default=None,
                   help="number of agents (default: the family's: narrow-corridor 2, "
                        "obstacle-dense 4, agent-dense 16, circle-swap 8)")
    p.add_argument("--obstacles", type=_count, default=None,
                   help="number of cylinders (default: the family's: obstacle-dense 20, "
                        "agent-dense 4 up to 32 agents, else 0)")
    p.add_argument("--name", default=None,
                   help="scenario name (default: the family's prefix and the seed, e.g. od-0000)")
    out_option(p, "scenario file to write (.json)")

    p = sub.add_parser("plan", parents=[common], help="plan trajectories for a scenario",
                       description="Plan trajectories for a scenario and write the plan. "
                                   "Exit 1 (the plan still written) when the plan is infeasible.")
    p.add_argument("scenario", metavar="SCENARIO", help="scenario file (.json)")
    p.add_argument("--method", required=True, choices=ALL_METHODS, metavar="METHOD",
                   help="pp: prioritized planning on a roadmap (the reliable choice); "
                        "scp: the straight line projected by SCP; straight: the straight line "
                        "(a baseline); pdm, dm, gdm: the diffusion planners, which need a trained "
                        "checkpoint (the shipped default one unless another is given)")
    p.add_argument("--seed", type=_seed, default=0, help="random seed (default: 0)")
    p.add_argument("--time-limit", type=_time_limit, default=None, metavar="S",
                   help=f"seconds the planner may take (default: {TIME_LIMIT_S:g})")
    p.add_argument("--qp-solver", choices=QP_SOLVERS, default=None,
                   help="inner QP solver of --method scp: proxqp (the paper's, default) or clarabel "
                        "(faster here)")
    out_option(p, "plan file to write (.json)")
    _add_sampler_options(p)

    p = sub.add_parser("check", parents=[common], help="check a plan against every constraint",
                       description="Check a plan against every constraint of DESIGN.md, continuous "
                                   "time included. Exit 0 feasible, 1 infeasible.")
    p.add_argument("scenario", metavar="SCENARIO", help="scenario file (.json)")
    p.add_argument("plan", metavar="PLAN", help="plan file (.json)")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of lines")

    p = sub.add_parser("project", parents=[common], help="repair a plan: the nearest feasible one",
                       description="Project a plan onto the feasible set (the nearest feasible plan, "
                                   "radii inflated by --margin) and write it. The exit status is "
                                   "check's verdict on the written plan.")
    p.add_argument("scenario", metavar="SCENARIO", help="scenario file (.json)")
    p.add_argument("plan", metavar="PLAN", help="plan file to repair (.json)")
    p.add_argument("--method", choices=PROJECTION_METHODS, default=None,
                   help="hybrid (default: newton, then ipopt where it fails), newton (fast), "
                        "alm (the paper's), scp, ipopt (exact, slow)")
    p.add_argument("--margin", type=_margin, default=None, metavar="M",
                   help="metres added to every agent radius (default: the tracker's error bound, "
                        "about 1 mm)")
    p.add_argument("--qp-solver", choices=QP_SOLVERS, default=None,
                   help="inner QP solver of --method alm and scp: proxqp (default) or clarabel")
    p.add_argument("--time-limit", type=_time_limit, default=None, metavar="S",
                   help=f"seconds the projection may take (default: {DEFAULT_TIME_LIMIT:g})")
    p.add_argument("--seed", type=_seed, default=0,
                   help="recorded in the certificate (the methods are deterministic; default: 0)")
    out_option(p, "plan file to write (.json)")

    p = sub.add_parser("simulate", parents=[common], help="execute a plan in MuJoCo and count contacts",
                       description="Execute a plan in MuJoCo with the tracking controller, count "
                                   "contacts and optionally render a video. Exit 1 when a robot made contact, "
                                   "missed its goal or lost its plan beyond the tracker's bound, "
                                   "with one FAILED line per cause.")
    p.add_argument("scenario", metavar="SCENARIO", help="scenario file (.json)")
    p.add_argument("plan", metavar="PLAN", help="plan file (.json)")
    p.add_argument("--video", default=None, metavar="FILE",
                   help="write a video of the run: .mp4 or .gif (default: none)")
    p.add_argument("--size", type=_size, default=(480, 360), metavar="WxH",
                   help="video size in pixels (default: 480x360)")
    p.add_argument("--camera", default="top", choices=("top", "tilted"),
                   help="video camera (default: top)")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of lines")

    p = sub.add_parser("plot", parents=[common], help="draw a plan as a picture",
                       description="Draw a plan: obstacles, each agent's start (dashed), goal "
                                   "(filled) and path, numbered, with check's verdict in the title.")
    p.add_argument("scenario", metavar="SCENARIO", help="scenario file (.json)")
    p.add_argument("plan", metavar="PLAN", help="plan file (.json)")
    out_option(p, "image to write: .png, .svg or .pdf")

    p = sub.add_parser("demo", parents=[common],
                       help="generate, plan, check, simulate and render into a folder",
                       description="Generate (or load) a scenario, plan it, check the plan, "
                                   "simulate it and render it into a folder. The folder is built "
                                   "beside and renamed at the end: an error leaves nothing.")
    p.add_argument("--out", default="demo_out", metavar="DIR",
                   help="folder for the outputs; its parent must exist; a previous demo folder "
                        "there is replaced (default: demo_out)")
    p.add_argument("--scenario", default=None, metavar="FILE",
                   help="scenario file to use instead of generating one (not with --family)")
    p.add_argument("--family", default=None, metavar="FAMILY",
                   help=f"family to generate: {families} (default: obstacle-dense)")
    p.add_argument("--method", default=None, choices=ALL_METHODS, metavar="METHOD",
                   help="planner (default: the first of pdm, pp, scp, straight that is available "
                        "and finds a feasible plan)")
    p.add_argument("--seed", type=_seed, default=0,
                   help="seed for the generator and the planner (default: 0)")
    p.add_argument("--size", type=_size, default=(480, 360), metavar="WxH",
                   help="video size in pixels (default: 480x360)")

    from .dataset import DEFAULT_TIME_LIMIT, MAX_COUNT, MAX_TIME_LIMIT, MAX_WORKERS

    p = sub.add_parser(
        "dataset", parents=[common], help="build a training dataset with the prioritized planner",
        description="Generate COUNT instances of each SPEC, solve them with the prioritized "
                    "planner, smooth each plan while it stays feasible, and write the solved ones "
                    "to one npz (padded to the largest agent and obstacle counts; format in "
                    "docs/dataset.md). The summary (JSON) goes to stdout, and to --summary FILE "
                    "if named. OUT only ever receives a complete build with at least one solved "
                    "instance: on Ctrl-C or SIGTERM what was solved goes to OUT's name with "
                    ".partial.npz (never replacing a file) and the exit status is 130; a build "
                    "that solved nothing writes nothing and exits 1.",
        epilog="example: pdmsim dataset obstacle-dense:4 narrow-corridor:2 agent-dense:32 "
               "circle-swap:16 --count 200 -o d.npz")
    p.add_argument("specs", nargs="+", metavar="SPEC",
                   help="FAMILY[:AGENTS[:OBSTACLES]], e.g. obstacle-dense:8:30 or agent-dense:64 "
                        "(counts left out: --agents/--obstacles, else the family's default)")
    p.add_argument("--count", type=int, required=True,
                   help=f"instances per SPEC (1 to {MAX_COUNT})")
    p.add_argument("--seed", type=int, default=0,
                   help="base seed (0 to 2**63-1); instance k uses a hash of (seed, k)")
    p.add_argument("--workers", type=int, default=None,
                   help=f"processes (1 to {MAX_WORKERS}; default: every core)")
    p.add_argument("--agents", type=int, default=None, help="agents, for SPECs that give none")
    p.add_argument("--obstacles", type=int, default=None, help="obstacles, for SPECs that give none")
    p.add_argument("--time-limit", type=float, default=None,
                   help=f"planner seconds per instance (above 0, at most {MAX_TIME_LIMIT:g}; "
                        f"default {DEFAULT_TIME_LIMIT:g})")
    p.add_argument("--no-smooth", action="store_true",
                   help="keep the planner's lattice paths (no smoothing and re-projection)")
    p.add_argument("--summary", default=None, metavar="FILE",
                   help="also write the summary to FILE (an existing FILE only with --force)")
    p.add_argument("--force", action="store_true", help="let --summary replace an existing FILE")
    p.add_argument("-o", "--out", required=True, help="the dataset, a .npz file (written atomically)")

    from .bench import DEFAULT_METHODS

    p = sub.add_parser("bench", parents=[common], help="run methods on benchmark suites: check, execute, summarize")
    p.add_argument("suites", nargs="+", metavar="SUITE",
                   help="suite file, or a name in assets/suites/ (NC1 NC2 OD1 OD2 AS1 AS2 CS16 SCALE64)")
    p.add_argument("--methods", default=",".join(DEFAULT_METHODS),
                   help=f"comma-separated (default: {','.join(DEFAULT_METHODS)})")
    p.add_argument("--instances", type=int, default=None, help="the first K instances of each suite")
    p.add_argument("--workers", type=int, default=None, help="processes (default: every core)")
    p.add_argument("--seed", type=int, default=0, help="base planner seed")
    p.add_argument("--plots", action="store_true", help="also write plots/SUITE.png")
    p.add_argument("--executor", default="process", choices=("process", "ray"),
                   help="worker processes (default) or a local Ray instance (pip install 'pdmsim[ray]')")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("-o", "--out", required=True,
                   help="output folder: rows.jsonl, rows.csv, summary.*; rerun to resume")

    p = sub.add_parser("train", parents=[common], help="train the score network on datasets")
    if with_train:  # its options import torch (seconds): only when the command is train
        from planners.diffusion.train import add_train_arguments

        add_train_arguments(p)
    return ap


# Options of the diffusion samplers (pdm, dm, gdm): flag -> SamplerOptions field. Unset flags
# keep the sampler's defaults (planners.diffusion.sample.SamplerOptions, docs/diffusion-sampling.md).
_SAMPLER_FLAGS = {"checkpoint": "checkpoint", "projection": "projection", "samples": "samples",
                  "levels": "levels", "steps_per_level": "steps_per_level", "step_size": "step_size",
                  "projected_levels": "projected_levels", "sigma_max": "sigma_max", "device": "device"}


def _add_sampler_options(p) -> None:
    g = p.add_argument_group("diffusion samplers (pdm, dm, gdm)")
    g.add_argument("--checkpoint", default=None, help="model checkpoint (default: the shipped one)")
    g.add_argument("--projection", default=None,
                   help="pdm: projection method inside the loop (newton, hybrid, alm, scp, ipopt)")
    g.add_argument("--samples", type=int, default=None, help="K joint samples in one batch; the shortest feasible is kept")
    g.add_argument("--levels", type=int, default=None, help="number of noise levels")
    g.add_argument("--steps-per-level", type=int, default=None, help="Langevin steps M per noise level")
    g.add_argument("--step-size", type=float, default=None, help="Langevin step alpha_i / sigma_i^2, in (0, 1)")
    g.add_argument("--projected-levels", default=None,
                   help="pdm: project the steps of the last this many levels, or 'all' (Algorithm 1)")
    g.add_argument("--sigma-max", type=float, default=None,
                   help="largest noise level, unit coordinates (default: the checkpoint's)")
    g.add_argument("--device", choices=("cpu", "cuda"), default=None, help="where the network runs (default cpu)")


def _sampler_options(a) -> dict:
    """The sampler options given on the command line, as SamplerOptions fields."""
    opts = {field: getattr(a, flag) for flag, field in _SAMPLER_FLAGS.items() if getattr(a, flag) is not None}
    if "projected_levels" in opts:
        v = opts["projected_levels"]
        if v == "all":
            opts["projected_levels"] = None
        else:
            try:
                opts["projected_levels"] = int(v)
            except ValueError:
                raise InputError(f"--projected-levels: expected an integer or 'all', got {v!r}") from None
    return opts


# --------------------------------------------------------------- loading


def _note(message: str) -> None:
    print(f"pdmsim: note: {message}", file=sys.stderr)


def _format_of(path) -> str | None:
    """The ``format`` field of a JSON file, or None (unreadable, not an object)."""
    from .fileio import read_json

    try:
        d = read_json(path)
    except InputError:
        return None
    return d.get("format") if isinstance(d, dict) else None


def _load_pair(scenario_path, plan_path):
    """(Scenario, Plan), with a hint when the two look swapped and a note when the plan was
    made for a scenario of another name."""
    from .plan import FORMAT as PLAN_FORMAT, load_plan
    from .scenario import FORMAT as SCENARIO_FORMAT, load_scenario

    try:
        scn = load_scenario(scenario_path)
        pl = load_plan(plan_path, scenario=scn)
    except InputError as err:
        if _format_of(scenario_path) == PLAN_FORMAT and _format_of(plan_path) == SCENARIO_FORMAT:
            raise InputError(f"{scenario_path} is a plan and {plan_path} a scenario: the arguments "
                             "look swapped (the order is SCENARIO PLAN)") from None
        raise err from None
    if pl.scenario != scn.name:
        _note(f"{plan_path} was made for scenario {pl.scenario!r}, not {scn.name!r} "
              f"({scenario_path}); checking it against {scenario_path} anyway")
    return scn, pl


def _output(path, *inputs) -> None:
    """Check an output path (see ``fileio.check_output_path``) and that it is none of the inputs."""
    from .fileio import check_output_path

    check_output_path(path)
    for src in inputs:
        if Path(src).exists() and Path(path).exists() and os.path.samefile(src, path):
            raise InputError(f"{path}: is also an input; write the output to another file")


def _require_finite(positions, who: str) -> None:
    """A planner's output must be finite: anything else is a bug (exit 3), not bad input."""
    import numpy as np

    if not np.isfinite(np.asarray(positions, dtype=float)).all():
        raise RuntimeError(f"{who} returned non-finite positions")


def _print_json(obj, where: str) -> None:
    from .fileio import strict_json

    print(strict_json(obj, where))


# --------------------------------------------------------------- commands


def cmd_generate(a) -> int:
    from .fileio import check_output_path
    from .generators import generate
    from .scenario import save_scenario

    check_output_path(a.out)
    scn = generate(a.family, seed=a.seed, n_agents=a.agents, n_obstacles=a.obstacles, name=a.name)
    save_scenario(scn, a.out)
    print(f"wrote {a.out}: {scn.family}, {scn.n_agents} agents, {scn.n_obstacles} obstacles")
    return 0


def cmd_plan(a) -> int:
    from planners.registry import plan

    from .constraints import check
    from .plan import Plan, save_plan
    from .scenario import load_scenario

    _output(a.out, a.scenario)
    if a.qp_solver is not None and a.method != "scp":
        raise InputError(f"--qp-solver: only for --method scp, not {a.method}")
    scn = load_scenario(a.scenario)
    options = {k: v for k, v in (("time_limit", a.time_limit), ("qp_solver", a.qp_solver))
               if v is not None}
    options.update(_sampler_options(a))
    out = plan(a.method, scn, seed=a.seed, **options)
    if out.trajectories is None:
        why = out.info.get("reason")
        print(f"pdmsim plan: {a.method} found no feasible plan for {a.scenario}"
              f"{f' ({why})' if why else ''}; nothing written", file=sys.stderr)
        return 1
    _require_finite(out.trajectories, f"planner {a.method}")
    report = check(scn, out.trajectories)
    info = {**out.info, "feasible": report.feasible}
    save_plan(Plan(scn.name, a.method, scn.dt, out.trajectories, info), a.out)
    print(f"wrote {a.out}: {a.method}, path length {report.path_length:.4f} m, "
          f"{'feasible' if report.feasible else 'INFEASIBLE'}")
    return 0 if report.feasible else 1


def cmd_check(a) -> int:
    from .constraints import check

    scn, pl = _load_pair(a.scenario, a.plan)
    r = check(scn, pl.trajectories, max_details=SHOWN_PROBLEMS)
    if a.json:
        _print_json(r.to_json(), "check --json")
    else:
        verdict = "feasible" if r.feasible else "INFEASIBLE"
        print(f"{verdict}: violation rate {r.violation_rate:.4g}% "
              f"({sum(r.violations.values())} of {sum(r.constraints.values())}), "
              f"max violation {r.max_violation:.3g} m, continuous collisions {r.continuous_collisions}, "
              f"path length {r.path_length:.4f} m")
        for line in r.details:
            print(f"  {line}")
        if r.more:
            print(f"  ...and {r.more} more")
    return 0 if r.feasible else 1


def cmd_project(a) -> int:
    from planners.projection import project

    from .constraints import check
    from .plan import Plan, save_plan

    _output(a.out, a.scenario)  # the plan itself may be repaired in place
    scn, pl = _load_pair(a.scenario, a.plan)
    kwargs = {k: v for k, v in (("method", a.method), ("qp_solver", a.qp_solver),
                                ("time_limit", a.time_limit)) if v is not None}
    res = project(scn, pl.trajectories, margin=a.margin, seed=a.seed, **kwargs)
    cert = res.certificate.to_dict()
    _require_finite(res.positions, f"projection {cert['method']}")
    report = check(scn, res.positions)  # the referee's verdict on what is written
    info = {"source_method": pl.method, "feasible": report.feasible,
            "feasible_with_margin": bool(res.feasible), "certificate": cert}
    save_plan(Plan(scn.name, f"project-{cert['method']}", scn.dt, res.positions, info), a.out)
    print(f"wrote {a.out}: {'feasible' if report.feasible else 'INFEASIBLE'} (check), "
          f"|Y - X| = {cert['distance']:.4g} m, {cert['time_s']:.3f} s, {cert['method']}")
    capped = (f" (down to {cert['margin_applied']:.3g} m near endpoints that cannot hold it)"
              if cert["margin_applied"] < cert["margin"] else "")
    print(f"with the margin {cert['margin']:.3g} m on every radius{capped}: "
          f"{'feasible' if res.feasible else 'NOT feasible'}, max violation {cert['max_violation']:.3g} m"
          + (f" ({cert['reason']})" if cert.get("reason") and not res.feasible else ""))
    return 0 if report.feasible else 1


def cmd_simulate(a) -> int:
    """Exit 0 when no robot made contact, every goal was reached and every robot followed its
    plan within the tracker's bound; else 1, with one line per cause (``Execution.causes``)."""
    import numpy as np

    from .pipeline import simulate_and_render
    from .render import VIDEO_SUFFIXES

    if a.video is not None:
        if Path(a.video).suffix.lower() not in VIDEO_SUFFIXES:
            raise InputError(f"--video: {a.video}: expected a .mp4 or .gif file name")
        _output(a.video, a.scenario, a.plan)
    scn, pl = _load_pair(a.scenario, a.plan)
    ex = simulate_and_render(scn, pl.trajectories, video=a.video, camera=a.camera,
                             width=a.size[0], height=a.size[1])
    out = ex.to_json()
    if a.json:
        _print_json(out, "simulate --json")
    else:
        mc = {k: "n/a" if v is None else f"{v:.4g} m" for k, v in out["min_clearance"].items()}
        reached = [t for t in ex.goal_times if t is not None]
        worst = int(np.argmax(ex.tracking_errors / ex.tracking_bounds))
        print(f"{out['contacts']} contact events ({out['contact_steps']} steps), "
              f"goals reached {out['goals_reached']}/{scn.n_agents}"
              f"{f' (the last at {max(reached):.2f} s)' if reached else ''}, "
              f"min clearance agent-agent {mc['agent_agent']}, agent-obstacle {mc['agent_obstacle']}")
        print(f"max tracking error {out['max_tracking_error']:.4g} m (agent {worst}: "
              f"{ex.tracking_errors[worst]:.4g} m of its bound {ex.tracking_bounds[worst]:.4g} m), "
              f"max force {100 * ex.max_force_ratio:.0f}% of the motor limit")
        for line in ex.causes:
            print(f"FAILED {line}")
        if a.video:
            print(f"video: {a.video}")
    return 0 if ex.ok else 1


def cmd_plot(a) -> int:
    from .constraints import check
    from .plot import IMAGE_SUFFIXES, plot_plan, verdict_title

    if Path(a.out).suffix.lower() not in IMAGE_SUFFIXES:
        raise InputError(f"--out: {a.out}: expected a .png, .svg or .pdf file name")
    _output(a.out, a.scenario, a.plan)
    scn, pl = _load_pair(a.scenario, a.plan)
    report = check(scn, pl.trajectories)
    plot_plan(scn, pl.trajectories, a.out, title=verdict_title(scn, pl.method, report))
    print(f"wrote {a.out}: {'feasible' if report.feasible else 'INFEASIBLE'}")
    return 0


def cmd_demo(a) -> int:
    from .pipeline import DEMO_FAMILY, run_demo

    if a.scenario is not None and a.family is not None:
        raise InputError("--family: not with --scenario (the scenario file is used as it is)")
    return run_demo(out_dir=Path(a.out), scenario_path=a.scenario, method=a.method, seed=a.seed,
                    family=a.family or DEMO_FAMILY, size=a.size)


def cmd_dataset(a) -> int:
    from .dataset import build_dataset
    from .fileio import check_output_path, write_json_atomic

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
                                smooth=not a.no_smooth, **kw)
    except InputError as err:  # the library names its arguments; the command names its options
        msg = str(err)
        for name, flag in (("count:", "--count:"), ("seed:", "--seed:"), ("workers:", "--workers:"),
                           ("time_limit:", "--time-limit:"), ("output:", "-o:")):
            if msg.startswith(name):
                msg = flag + msg[len(name):]
        raise InputError(msg) from None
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


def cmd_bench(a) -> int:
    from .bench import run_bench, summary_markdown

    methods = [m.strip() for m in a.methods.split(",") if m.strip()]
    res = run_bench(a.suites, methods, a.out, instances=a.instances, workers=a.workers,
                    seed=a.seed, plots=a.plots, progress=not a.no_progress, executor=a.executor)
    print(summary_markdown(res["summary"]), end="")
    for m, why in res["unavailable"].items():
        print(f"unavailable: {m}: {why}", file=sys.stderr)
    print(f"{res['rows_this_run']} plans this run, {res['skipped_done']} resumed, "
          f"{res['wall_time_s']:.1f} s; results in {a.out}")
    return 130 if res["interrupted"] else 0


def cmd_train(a) -> int:
    from planners.diffusion.train import run_train

    return run_train(a)


COMMANDS = {"generate": cmd_generate, "plan": cmd_plan, "check": cmd_check, "project": cmd_project,
            "simulate": cmd_simulate, "plot": cmd_plot, "demo": cmd_demo, "dataset": cmd_dataset,
            "bench": cmd_bench, "train": cmd_train}


# --------------------------------------------------------------- entry point


_MAIN_PID: int | None = None


def _on_sigterm(signum, frame):
    if os.getpid() != _MAIN_PID:  # a forked worker (e.g. the dataset's pool): die as by default
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        os.kill(os.getpid(), signal.SIGTERM)
        return
    raise _Terminated()


def _silence_stdout() -> None:
    """Point the process's stdout at /dev/null, so that the interpreter's final flush of a
    closed or full stdout does not print a second error."""
    try:
        fd = sys.stdout.fileno()
    except (AttributeError, OSError, ValueError):
        return
    try:
        null = os.open(os.devnull, os.O_WRONLY)
        os.dup2(null, fd)
        os.close(null)
    except OSError:
        pass


def main(argv=None) -> int:
    """Run one command; returns its exit status (see the module docstring)."""
    from .fileio import deferred_commits

    global _MAIN_PID
    _MAIN_PID = os.getpid()
    argv = list(sys.argv[1:] if argv is None else argv)
    debug = bool(os.environ.get(DEBUG_ENV)) or "--debug" in argv
    command = "pdmsim"
    try:
        previous = signal.signal(signal.SIGTERM, _on_sigterm)
    except ValueError:  # not the main thread: leave SIGTERM alone
        previous = None
    try:
        word = next((t for t in argv if not t.startswith("-")), None)
        args = build_parser(with_train=word == "train").parse_args(argv)
        command = f"pdmsim {args.command}"
        with deferred_commits():
            code = COMMANDS[args.command](args)
            sys.stdout.flush()  # a full or closed stdout fails here, before any output is renamed
        return code
    except InputError as err:
        msg = str(err)
        print(msg if msg.startswith("pdmsim") else f"{command}: error: {msg}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # stdout closed early (e.g. piped into head): stop quietly
        _silence_stdout()
        return 141
    except _Terminated:
        print(f"{command}: terminated (SIGTERM); nothing written", file=sys.stderr)
        return 143
    except KeyboardInterrupt:
        print(f"{command}: interrupted; nothing written", file=sys.stderr)
        return 130
    except OSError as err:  # the disk, a folder or stdout refused what we wrote
        where = err.filename or "output"
        print(f"{command}: error: {where}: {err.strerror or err}; nothing written", file=sys.stderr)
        _silence_stdout()
        return 2
    except Exception as err:  # noqa: BLE001 - the contract: one line, exit 3
        if debug:
            import traceback

            traceback.print_exc()
        what = " ".join(str(err).split())[:300]
        print(f"{command}: internal error: {type(err).__name__}: {what}"
              + ("" if debug else f" (run with --debug or {DEBUG_ENV}=1 for the traceback)"),
              file=sys.stderr)
        return 3
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


if __name__ == "__main__":
    sys.exit(main())
