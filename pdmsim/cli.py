"""The ``pdmsim`` command: one entry point, subcommands as DESIGN.md lists them.

Exit status: 0 success, 1 the plan is infeasible or made contact, 2 bad input or usage
(one line on stderr naming the file, agent or field; no traceback, no partial output).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from .errors import InputError


class _Parser(argparse.ArgumentParser):
    """argparse that reports usage errors on one line (exit 2) instead of a usage block."""

    def error(self, message):
        raise InputError(f"{self.prog}: {message}")


def _add_common_out(p, required=True):
    p.add_argument("-o", "--out", required=required, help="output file (written atomically)")


def build_parser(with_train: bool = True) -> argparse.ArgumentParser:
    from planners.registry import ALL_METHODS

    ap = _Parser(prog="pdmsim",
                 description="Plan collision-free trajectories for teams of disc robots and prove "
                             "them in MuJoCo.",
                 epilog="Exit status: 0 success (check: feasible; simulate: no contact), 1 the plan "
                        "is infeasible or made contact, 2 bad input or usage.")
    sub = ap.add_subparsers(dest="command", required=True, parser_class=_Parser)

    p = sub.add_parser("generate", help="generate a scenario of a family")
    p.add_argument("family")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--agents", type=int, default=None)
    p.add_argument("--obstacles", type=int, default=None)
    p.add_argument("--name", default=None)
    _add_common_out(p)

    p = sub.add_parser("plan", help="plan trajectories for a scenario")
    p.add_argument("scenario")
    p.add_argument("--method", required=True, choices=ALL_METHODS)
    p.add_argument("--seed", type=int, default=0)
    _add_common_out(p)
    _add_sampler_options(p)

    p = sub.add_parser("check", help="check a plan against every constraint")
    p.add_argument("scenario")
    p.add_argument("plan")
    p.add_argument("--json", action="store_true", help="print one JSON object")

    p = sub.add_parser("project", help="repair a plan: the nearest feasible one")
    p.add_argument("scenario")
    p.add_argument("plan")
    p.add_argument("--method", default=None,
                   help="newton, alm, scp, ipopt or hybrid (default: hybrid = newton, then ipopt where it fails)")
    p.add_argument("--margin", type=float, default=None,
                   help="metres added to every agent radius (default: the tracker's error bound)")
    p.add_argument("--qp-solver", default=None,
                   help="inner QP solver of alm and scp: proxqp (default) or clarabel")
    p.add_argument("--seed", type=int, default=0)
    _add_common_out(p)

    p = sub.add_parser("simulate", help="execute a plan in MuJoCo and count contacts")
    p.add_argument("scenario")
    p.add_argument("plan")
    p.add_argument("--video", default=None, help="write an .mp4 or .gif of the run")
    p.add_argument("--camera", default="top", choices=("top", "tilted"))
    p.add_argument("--json", action="store_true", help="print one JSON object")

    p = sub.add_parser("demo", help="generate, plan, check, simulate and render into a folder")
    p.add_argument("--out", default="demo_out", help="folder for the outputs (default: demo_out)")
    p.add_argument("--scenario", default=None, help="scenario file (default: generate one)")
    p.add_argument("--family", default="obstacle-dense", help="family to generate (default: obstacle-dense)")
    p.add_argument("--method", default=None, help="planner (default: the best one present)")
    p.add_argument("--seed", type=int, default=0, help="seed for the generator and the planner")

    p = sub.add_parser("dataset", help="build a training dataset with the prioritized planner")
    p.add_argument("family")
    p.add_argument("--count", type=int, required=True)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--workers", type=int, default=None)
    p.add_argument("--agents", type=int, default=None)
    p.add_argument("--obstacles", type=int, default=None)
    p.add_argument("--time-limit", type=float, default=None, help="seconds per instance")
    _add_common_out(p)

    p = sub.add_parser("train", help="train the score network on datasets")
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


# --------------------------------------------------------------- commands


def cmd_generate(a) -> int:
    from .generators import generate
    from .scenario import save_scenario

    scn = generate(a.family, seed=a.seed, n_agents=a.agents, n_obstacles=a.obstacles, name=a.name)
    save_scenario(scn, a.out)
    print(f"wrote {a.out}: {scn.family}, {scn.n_agents} agents, {scn.n_obstacles} obstacles")
    return 0


def cmd_plan(a) -> int:
    from planners.registry import plan

    from .constraints import check
    from .plan import Plan, save_plan
    from .scenario import load_scenario

    scn = load_scenario(a.scenario)
    out = plan(a.method, scn, seed=a.seed, **_sampler_options(a))
    if out.trajectories is None:
        why = out.info.get("reason")
        print(f"pdmsim plan: {a.method} found no feasible plan for {a.scenario}"
              f"{f' ({why})' if why else ''}; nothing written", file=sys.stderr)
        return 1
    report = check(scn, out.trajectories)
    info = {**out.info, "feasible": report.feasible}
    save_plan(Plan(scn.name, a.method, scn.dt, out.trajectories, info), a.out)
    print(f"wrote {a.out}: {a.method}, path length {report.path_length:.4f} m, "
          f"{'feasible' if report.feasible else 'INFEASIBLE'}")
    return 0 if report.feasible else 1


def _load_pair(scenario_path, plan_path):
    from .plan import load_plan
    from .scenario import load_scenario

    scn = load_scenario(scenario_path)
    return scn, load_plan(plan_path, scenario=scn)


def cmd_check(a) -> int:
    from .constraints import check

    scn, pl = _load_pair(a.scenario, a.plan)
    r = check(scn, pl.trajectories)
    if a.json:
        print(json.dumps(r.to_json()))
    else:
        verdict = "feasible" if r.feasible else "INFEASIBLE"
        print(f"{verdict}: violation rate {r.violation_rate:.4g}% "
              f"({sum(r.violations.values())} of {sum(r.constraints.values())}), "
              f"max violation {r.max_violation:.3g} m, continuous collisions {r.continuous_collisions}, "
              f"path length {r.path_length:.4f} m")
        for line in r.details:
            print(f"  {line}")
    return 0 if r.feasible else 1


def cmd_project(a) -> int:
    from planners.projection import project

    from .plan import Plan, save_plan

    scn, pl = _load_pair(a.scenario, a.plan)
    if a.margin is not None and a.margin < 0:
        raise InputError(f"--margin: must be >= 0, got {a.margin:g}")
    kwargs = {} if a.method is None else {"method": a.method}
    if a.qp_solver is not None:
        kwargs["qp_solver"] = a.qp_solver
    res = project(scn, pl.trajectories, margin=a.margin, seed=a.seed, **kwargs)
    cert = res.certificate.to_dict()
    info = {"source_method": pl.method, "feasible": bool(res.feasible), "certificate": cert}
    save_plan(Plan(scn.name, f"project-{cert.get('method', a.method)}", scn.dt, res.positions, info), a.out)
    state = "feasible" if res.feasible else "NOT feasible"
    print(f"wrote {a.out}: {state}, max violation {cert.get('max_violation', float('nan')):.3g} m, "
          f"{cert.get('time_s', float('nan')):.3f} s")
    return 0 if res.feasible else 1


def cmd_simulate(a) -> int:
    from .pipeline import simulate_and_render

    scn, pl = _load_pair(a.scenario, a.plan)
    if a.video is not None and Path(a.video).suffix.lower() not in (".mp4", ".gif"):
        raise InputError(f"--video: {a.video}: expected a .mp4 or .gif file name")
    ex = simulate_and_render(scn, pl.trajectories, video=a.video, camera=a.camera)
    out = ex.to_json()
    if a.json:
        print(json.dumps(out))
    else:
        mc = {k: "n/a" if v is None else f"{v:.4g} m" for k, v in out["min_clearance"].items()}
        print(f"{out['contacts']} contact events ({out['contact_steps']} steps), "
              f"goals reached {out['goals_reached']}/{scn.n_agents}, "
              f"min clearance agent-agent {mc['agent_agent']}, agent-obstacle {mc['agent_obstacle']}, "
              f"max tracking error {out['max_tracking_error']:.4g} m")
        if a.video:
            print(f"video: {a.video}")
    return 0 if out["contacts"] == 0 else 1


def cmd_demo(a) -> int:
    from .pipeline import run_demo

    return run_demo(out_dir=Path(a.out), scenario_path=a.scenario, method=a.method, seed=a.seed,
                    family=a.family)


def cmd_dataset(a) -> int:
    from .dataset import build_dataset

    if a.count < 1:
        raise InputError(f"--count: must be at least 1, got {a.count}")
    kw = {} if a.time_limit is None else {"time_limit": a.time_limit}
    summary = build_dataset(a.family, a.count, a.out, seed=a.seed, workers=a.workers,
                            n_agents=a.agents, n_obstacles=a.obstacles, **kw)
    print(json.dumps(summary))
    return 130 if summary.get("interrupted") else 0


def cmd_train(a) -> int:
    from planners.diffusion.train import run_train

    return run_train(a)


COMMANDS = {"generate": cmd_generate, "plan": cmd_plan, "check": cmd_check, "project": cmd_project,
            "simulate": cmd_simulate, "demo": cmd_demo, "dataset": cmd_dataset, "train": cmd_train}


def main(argv=None) -> int:
    try:
        argv = sys.argv[1:] if argv is None else list(argv)
        command = next((t for t in argv if not t.startswith("-")), None)
        args = build_parser(with_train=command == "train").parse_args(argv)
        return COMMANDS[args.command](args)
    except InputError as err:
        msg = str(err)
        print(msg if msg.startswith("pdmsim") else f"pdmsim: error: {msg}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # stdout closed early (e.g. piped into head): stop quietly
        sys.stderr.close()
        return 141
    except OSError as err:  # e.g. an output folder that cannot be written
        where = err.filename or "output"
        print(f"pdmsim: error: {where}: {err.strerror or err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("pdmsim: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
