"""Benchmark of the diffusion planners (their sampling-time and success targets), printed as one table per case.

    python scripts/bench_diffusion.py                       # every case, 10 instances each
    python scripts/bench_diffusion.py --cases obstacle-dense:4 --instances 20 --methods pdm,dm,pp
    python scripts/bench_diffusion.py --json out.json       # also every row as JSON

Instances: ``generate(family, seed=BASE + i, n_agents=N)``, BASE = 7_000_000 (training builds
draw their instances' seeds from ``pdmsim.dataset.instance_seed``: 63-bit SeedSequence
states, so these small seeds are not in them). Every plan is judged here by
``pdmsim.constraints.check`` with every radius grown by the tracker's margin
(``pdmsim.margins.plan_margins``: rest-aware), continuous time included: "success" is that verdict.

Methods (one model, the same seed and sampler settings for every diffusion row):

- ``pdm``: the default PDM; ``pdm-alm``: the same loop with the paper's projection (``alm``);
  ``pdm-all``: Algorithm 1 as written, every level projected; ``pdm-p4``: only the last 4;
  ``pdm-g``: GDM's guidance on the unprojected levels (weight --pdm-guidance, else 0.2);
  ``pdm-l1``: the first projection's local try with the method's full outer budget (the
  default stops it at ``SamplerOptions.local_outer``);
- ``dm``, ``gdm``: no constraint handling / penalty guidance;
- ablations: ``line-proj`` the default projection of the straight line; ``dm-proj`` DM
  followed by one (cold) projection; ``zero-score`` the PDM loop with the score set to zero
  (D(x) = x: projected noise);
- ``pp``: the prioritized planner (the training data's planner), the length reference.

Columns: success % (feasible with the margins, continuous time included); mean violation rate
% (the paper's metric, with the margins); total path length over the instances both solve,
against pp's, against the projected straight line's (line-proj) and against pdm's; mean and
max time per plan; the mean split network / projection [s]; the share of plans with a
fallback step (a projection whose result came from a re-routed or prioritized start) and the
mean number of such steps per plan (``info.fallback_steps``); the share of plans whose first
certified projection started from the model's own sample (``first_start == sample``; for
line-proj and dm-proj: the projection certified from its input); per agent, over every plan
returned (feasible or not; ``pdmsim.plan_metrics``): the share whose centre enters a cylinder
and whose disc touches one (for dm: the unprojected sample), the share whose path is longer
than 1.3x its own shortest free path (loops), and the count of agents that turn back on
themselves three or more times within 5 cm of an endpoint (dithering), and the count of agents
with a start or goal closer to a wall, a cylinder or another agent's endpoint than the full
margin allows (capped: the margins' endpoint ramp forbids them to wait there; a property of the
instance, the same in every row); and for pdm, the median
over instances of pdm's time over dm's. Above each table: the targets for the case
(time: the bound of the smallest agent count at or above the case's).

``--reuse OLD.json`` takes the rows of pp, line-proj and zero-score (which do not depend on the
network's weights; zero-score uses only the checkpoint's noise range) from the --json file of
the same cases, so a new checkpoint is measured in a fraction of the time; their times are
then those recorded in that file.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from pdmsim.generators import generate  # noqa: E402
from pdmsim.margins import check_with_margins, endpoint_clearances, tracking_margins  # noqa: E402
from pdmsim.plan_metrics import cylinder_entry, dithering, loops, shortest_free_lengths  # noqa: E402
from planners.diffusion.denoiser import ZeroScore  # noqa: E402
from planners.diffusion.sample import SamplerOptions, load_model, plan_diffusion  # noqa: E402
from planners.projection.api import FALLBACK_STARTS  # noqa: E402
from planners.repair import repair  # noqa: E402

BASE_SEED = 7_000_000
CASES = ("obstacle-dense:4", "narrow-corridor:4", "circle-swap:8", "circle-swap:16", "agent-dense:16",
         "agent-dense:32", "agent-dense:64")
METHODS = ("pdm", "dm", "gdm", "pp", "line-proj", "dm-proj", "zero-score", "pdm-alm")
MODEL_FREE = ("pp", "line-proj", "zero-score")  # rows that do not depend on the network's weights
SUCCESS_TARGET = 99  # % feasible with the margins, continuous time included, on every family
SAMPLE_TARGETS = {"narrow-corridor": 100, "circle-swap": 100}  # % first_start = sample; 90 elsewhere
TIME_TARGETS = {4: 2.0, 9: 10.0, 64: 30.0}  # agents -> s per PDM plan (the smallest bound at or above N)
LOOP_TARGET, ENTRY_TARGET = 5, 10  # % of agents looping (every family); % of DM agents entering (obstacle-dense)


def measures(scn, P, shortest: np.ndarray) -> dict:
    """Per-agent measures of a returned plan P (N, H, 2) [m], as counts over its agents
    (``pdmsim.plan_metrics``): centres entering a cylinder, discs touching one, paths
    looping (of the agents with a free path), agents dithering near an endpoint; and the
    agents with an endpoint whose clearance is below the full margin (those the margins'
    endpoint ramp forbids to wait there)."""
    entered, touched = cylinder_entry(scn, P)
    capped = (endpoint_clearances(scn) < tracking_margins(scn)[:, None]).any(axis=1)
    return {"agents": scn.n_agents, "capped": int(capped.sum()), "entered": int(entered.sum()), "touched": int(touched.sum()),
            "loops": int(loops(scn, P, shortest).sum()), "loop_agents": int(np.isfinite(shortest).sum()),
            "dither": int(dithering(scn, P).sum())}


def run_method(name: str, scn, seed: int, opt: SamplerOptions, model, zero) -> dict:
    """One plan: {ok, violation_rate, length, time_s, network_s, projection_s, fallback,
    fallback_steps, sample_start} and the plan itself under "P" (None if none came back)."""
    t0 = time.perf_counter()
    net = proj_s = 0.0
    fallback, sample_start, fallback_steps = False, None, None
    if name in ("pdm", "dm", "gdm", "pdm-alm", "pdm-all", "pdm-p4", "pdm-g", "pdm-l1", "zero-score", "dm-proj"):
        method = "dm" if name == "dm-proj" else name if name in ("dm", "gdm") else "pdm"
        o = {"pdm-alm": replace(opt, projection="alm"), "pdm-all": replace(opt, projected_levels=None),
             "pdm-p4": replace(opt, projected_levels=4),
             "pdm-g": replace(opt, pdm_guidance=opt.pdm_guidance or 0.2),
             "pdm-l1": replace(opt, local_outer=None)}.get(name, opt)
        out = plan_diffusion(method, scn, seed=seed, options=o, model=zero if name == "zero-score" else model)
        P = out.trajectories
        net, proj_s = out.info.get("network_time_s", 0.0), out.info.get("projection_time_s", 0.0)
        fallback = bool(out.info.get("fallback", False))
        fallback_steps = out.info.get("fallback_steps")
        if "first_start" in out.info:
            sample_start = out.info["first_start"] == "sample"
        if name == "dm-proj":
            t1 = time.perf_counter()
            res = repair(scn, P, method=opt.projection, time_limit=opt.time_limit)
            proj_s = time.perf_counter() - t1
            fallback = res.certificate.start in FALLBACK_STARTS
            sample_start, fallback_steps = res.feasible and not fallback, int(fallback)
            P = res.positions if res.feasible else None
    elif name == "line-proj":
        res = repair(scn, scn.straight_line(), method=opt.projection, time_limit=opt.time_limit)
        proj_s = time.perf_counter() - t0
        fallback = res.certificate.start in FALLBACK_STARTS
        sample_start, fallback_steps = res.feasible and not fallback, int(fallback)
        P = res.positions if res.feasible else None
    elif name == "pp":
        from planners.classical.prioritized import plan_prioritized

        res = plan_prioritized(scn, seed=seed, time_limit=60.0)
        P = res.trajectories if res.solved else None
    else:
        raise SystemExit(f"unknown method {name}")
    row = {"time_s": time.perf_counter() - t0, "network_s": net, "projection_s": proj_s, "fallback": fallback,
           "fallback_steps": fallback_steps, "sample_start": sample_start, "P": P}
    if P is None:
        return {"ok": False, "violation_rate": None, "length": None, "raw_length": None, **row}
    rep = check_with_margins(scn, P)
    return {"ok": bool(rep.feasible), "violation_rate": rep.violation_rate,
            "length": rep.path_length if rep.feasible else None, "raw_length": rep.path_length, **row}


def summarise(case: str, rows: dict) -> list[dict]:
    """Per method: the table's columns, from rows[method] = list of per-instance dicts."""
    def common_len(a, b):
        pairs = [(x["length"], y["length"]) for x, y in zip(rows[a], rows[b]) if x["ok"] and y["ok"]]
        return (sum(p for p, _ in pairs) / sum(q for _, q in pairs)) if pairs else float("nan")

    def raw_len(a):  # every plan returned, feasible or not, where pp solved
        pairs = [(x["raw_length"], y["length"]) for x, y in zip(rows[a], rows["pp"])
                 if x["raw_length"] is not None and y["ok"]]
        return (sum(p for p, _ in pairs) / sum(q for _, q in pairs)) if pairs else float("nan")

    out = []
    for m, rs in rows.items():
        vr = [r["violation_rate"] for r in rs if r["violation_rate"] is not None]
        d = {"case": case, "method": m, "n": len(rs), "success_pct": 100.0 * np.mean([r["ok"] for r in rs]),
             "violation_rate": float(np.mean(vr)) if vr else float("nan"),
             "length_vs_pp": common_len(m, "pp") if "pp" in rows else float("nan"),
             "raw_length_vs_pp": raw_len(m) if "pp" in rows else float("nan"),
             "length_vs_pdm": common_len(m, "pdm") if "pdm" in rows else float("nan"),
             "time_mean": float(np.mean([r["time_s"] for r in rs])), "time_max": float(np.max([r["time_s"] for r in rs])),
             "network_s": float(np.mean([r["network_s"] for r in rs])),
             "projection_s": float(np.mean([r["projection_s"] for r in rs])),
             "fallback_pct": 100.0 * np.mean([r["fallback"] for r in rs]),
             "length_vs_line": common_len(m, "line-proj") if "line-proj" in rows else float("nan")}
        steps = [r["fallback_steps"] for r in rs if r.get("fallback_steps") is not None]
        d["fallback_steps"] = float(np.mean(steps)) if steps else float("nan")
        got = [r for r in rs if "agents" in r]  # rows with a plan (and, from older --reuse files, measured)
        agents, free = sum(r["agents"] for r in got), sum(r["loop_agents"] for r in got)
        share = (lambda key, of: 100.0 * sum(r[key] for r in got) / of if of else float("nan"))
        d.update(entered_pct=share("entered", agents), touched_pct=share("touched", agents),
                 loops_pct=share("loops", free), dither_agents=sum(r["dither"] for r in got) if got else None,
                 capped_agents=sum(r.get("capped", 0) for r in got) if got else None,
                 measured_agents=agents)
        ss = [r.get("sample_start") for r in rs if r.get("sample_start") is not None]
        d["sample_start_pct"] = 100.0 * np.mean(ss) if ss else float("nan")
        if m == "pdm" and "dm" in rows:
            d["pdm_over_dm_time"] = float(np.median([a["time_s"] / b["time_s"] for a, b in zip(rs, rows["dm"])]))
        out.append(d)
    return out


def print_table(case: str, summary: list[dict]) -> None:
    """The case's table (markdown) under a line of its targets."""
    fam, n = case.split(":")
    bound = min((t for k, t in TIME_TARGETS.items() if k >= int(n)), default=float("nan"))
    print(f"\n{case} (targets: success >= {SUCCESS_TARGET} %; pdm: first start = sample >= "
          f"{SAMPLE_TARGETS.get(fam, 90)} %, length / pp <= 1.00 and / line-proj < 1, loops <= {LOOP_TARGET} %, "
          f"0 dithering agents, time <= {bound:g} s, pdm / dm time <= 3; dm entry <= {ENTRY_TARGET} % on "
          "obstacle-dense)")
    cols = [("method", "{method}"), ("n", "{n}"), ("success %", "{success_pct:.0f}"),
            ("viol. rate %", "{violation_rate:.4g}"), ("length / pp", "{length_vs_pp:.3f}"),
            ("any plan's length / pp", "{raw_length_vs_pp:.3f}"), ("length / line-proj", "{length_vs_line:.3f}"),
            ("length / pdm", "{length_vs_pdm:.3f}"), ("time mean [s]", "{time_mean:.2f}"),
            ("time max [s]", "{time_max:.2f}"), ("network [s]", "{network_s:.2f}"),
            ("projection [s]", "{projection_s:.2f}"), ("fallback %", "{fallback_pct:.0f}"),
            ("fallback steps", "{fallback_steps:.2f}"), ("first start = sample %", "{sample_start_pct:.0f}"),
            ("entry %", "{entered_pct:.0f}"), ("touch %", "{touched_pct:.0f}"), ("loops %", "{loops_pct:.1f}"),
            ("dithering agents", "{dither_agents}"), ("capped agents", "{capped_agents}"), ("pdm / dm time", "{pdm_over_dm_time:.2f}")]
    print("| " + " | ".join(c for c, _ in cols) + " |")
    print("|" + "---|" * len(cols))
    for d in summary:
        d = {"pdm_over_dm_time": float("nan"), **d}
        print("| " + " | ".join(f.format(**d) for _, f in cols) + " |", flush=True)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--cases", default=",".join(CASES), help="family:N,...")
    ap.add_argument("--instances", type=int, default=10)
    ap.add_argument("--methods", default=",".join(METHODS))
    ap.add_argument("--checkpoint", default=None)
    ap.add_argument("--seed", type=int, default=0, help="the sampler's seed (the same for every instance)")
    ap.add_argument("--json", default=None, help="write the options, the table and every instance's row here")
    ap.add_argument("--reuse", default=None,
                    help="take the rows of the methods that do not use the model (pp, line-proj, zero-score) "
                         "from these earlier --json outputs (comma-separated) where case and instance match")
    for f in ("samples", "levels", "steps_per_level", "projected_levels"):
        ap.add_argument("--" + f.replace("_", "-"), type=int, default=None)
    ap.add_argument("--step-size", type=float, default=None)
    ap.add_argument("--pdm-guidance", type=float, default=None)
    ap.add_argument("--sigma-max", type=float, default=None)
    ap.add_argument("--projection", default=None)
    ap.add_argument("--time-limit", type=float, default=None,
                    help="hard stop of each diffusion plan and projection [s] (default: the sampler's); raise it on a "
                         "loaded machine, where a plan stopped at the limit is the loop's last projection, not its end")
    ap.add_argument("--all-levels", action="store_true", help="project every level (Algorithm 1)")
    a = ap.parse_args(argv)
    over = {f: getattr(a, f) for f in ("samples", "levels", "steps_per_level", "projected_levels", "step_size",
                                        "sigma_max", "projection", "pdm_guidance", "time_limit") if getattr(a, f) is not None}
    if a.all_levels:
        over["projected_levels"] = None
    opt = replace(SamplerOptions(checkpoint=a.checkpoint), **over).validated()
    torch.set_num_threads(opt.threads or torch.get_num_threads())
    model, meta, path = load_model(opt.checkpoint, opt.device)
    zero = ZeroScore(model)
    methods = a.methods.split(",")
    print(f"# checkpoint {path}; sampler {opt}")
    t_all = time.perf_counter()
    warm = generate("circle-swap", seed=1, n_agents=2)  # the first network call's one-time cost
    plan_diffusion("dm", warm, options=replace(opt, levels=1, steps_per_level=1), model=model)
    table, instances = [], {}
    old = {}
    for f in (a.reuse.split(",") if a.reuse else []):
        old.update(json.loads(Path(f).read_text())["instances"])
    for case in a.cases.split(","):
        fam, n = case.split(":")
        rows = {m: [] for m in methods}
        for i in range(a.instances):
            scn = generate(fam, seed=BASE_SEED + i, n_agents=int(n))
            shortest = shortest_free_lengths(scn)
            for m in methods:
                prev = old.get(case, {}).get(m, [])
                if m in MODEL_FREE and i < len(prev):
                    rows[m].append(prev[i])
                    continue
                row = run_method(m, scn, a.seed, opt, model, zero)
                P = row.pop("P")
                rows[m].append(row if P is None else {**row, **measures(scn, P, shortest)})
            ok = " ".join(f"{m}:{'ok' if rows[m][-1]['ok'] else '--'}{rows[m][-1]['time_s']:.1f}s" for m in methods)
            print(f"  {case} #{i}: {ok}", flush=True)
        summary = summarise(case, rows)
        table += summary
        instances[case] = rows
        print_table(case, summary)
    print(f"\nwall time {time.perf_counter() - t_all:.0f} s")
    if a.json:
        Path(a.json).write_text(json.dumps({"options": str(opt), "checkpoint": path, "rows": table,
                                            "instances": instances}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
