"""Compare checkpoints on unseen instances by what a trained model should achieve.

    python scripts/eval_checkpoint.py CKPT [CKPT ...] [--cases obstacle-dense:4,wide:4] [--instances 3]
                                      [--no-pdm] [--json OUT]

Instances: ``generate(family, seed=7_000_000 + i, n_agents=N)`` (bench_diffusion's), solved
once by the prioritized planner (its plan is the reference for every checkpoint). Per
checkpoint and case:

- ``denoise``: RMS error of D(x0 + sigma n; sigma) on pp's plans over the straight line's
  error (sigma = 0.5 unit; seeded noise; lower is better; 1.33 for D(x) = x on obstacle-dense);
- ``dm_entry``, ``dm_touch``: share of DM's agents whose centre enters a cylinder, and whose
  disc touches one, on the unprojected sample's path (``pdmsim.plan_metrics.cylinder_entry``:
  between waypoints too);
- ``pdm_ok``, ``pdm_len_pp`` (total PDM length over pp's, instances both solve),
  ``pdm_sample`` (share of feasible PDM plans with ``info.first_start == "sample"``: the first
  projection certified from the model's own sample), ``pdm_s`` (mean time per plan).
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pdmsim.constraints import path_length  # noqa: E402
from pdmsim.generators import generate  # noqa: E402
from pdmsim.margins import check_with_margins  # noqa: E402
from pdmsim.plan_metrics import cylinder_entry  # noqa: E402
from planners.classical.prioritized import plan_prioritized  # noqa: E402
from planners.diffusion.checkpoint import load_checkpoint  # noqa: E402
from planners.diffusion.conditioning import conditioning_from_scenario  # noqa: E402
from planners.diffusion.sample import SamplerOptions, plan_diffusion  # noqa: E402

BASE_SEED = 7_000_000


def denoise_ratio(model, scn, X, sigma=0.5, seed=0) -> tuple[float, float]:
    """(squared error of D, squared error of the straight line), interior waypoints, unit; on
    the model's device (the noise is drawn on the CPU, the same on every device)."""
    dev = next(model.parameters()).device
    cond, frame = conditioning_from_scenario(scn, device=dev)
    x0 = torch.as_tensor(frame.to_unit(X), dtype=torch.float32)[None]
    g = torch.Generator().manual_seed(seed)
    x = (x0 + sigma * torch.randn(x0.shape, generator=g)).to(dev)
    x0 = x0.to(dev)
    with torch.no_grad():
        d = model(x, torch.tensor(sigma, device=dev), cond)
    line = cond.straight_line(x0.shape[2])
    return float((d - x0)[:, :, 1:-1].square().sum()), float((line - x0)[:, :, 1:-1].square().sum())


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("checkpoints", nargs="+")
    ap.add_argument("--cases", default="obstacle-dense:4,narrow-corridor:4,wide:4")
    ap.add_argument("--instances", type=int, default=3)
    ap.add_argument("--no-pdm", action="store_true")
    ap.add_argument("--time-limit", type=float, default=None, help="PDM's time limit [s] (default: the sampler's)")
    ap.add_argument("--json", default=None)
    a = ap.parse_args()
    torch.set_num_threads(1)
    models = {c: load_checkpoint(c)[0] for c in a.checkpoints}
    opt = SamplerOptions() if a.time_limit is None else SamplerOptions(time_limit=a.time_limit)
    rows = []
    for case in a.cases.split(","):
        fam, n = case.split(":")
        inst = []
        for i in range(a.instances):
            scn = generate(fam, seed=BASE_SEED + i, n_agents=int(n))
            res = plan_prioritized(scn, seed=0, time_limit=60.0)
            inst.append((scn, res.trajectories if res.solved else None))
        for ck, model in models.items():
            num = den = 0.0
            entered, touched, ok, lens, pp_lens, sample, times = [], [], [], [], [], [], []
            for scn, X in inst:
                if X is not None:
                    e, l0 = denoise_ratio(model, scn, X)
                    num, den = num + e, den + l0
                P = plan_diffusion("dm", scn, seed=0, model=model).trajectories
                if scn.n_obstacles:
                    e, t = cylinder_entry(scn, P)
                    entered, touched = entered + e.tolist(), touched + t.tolist()
                if a.no_pdm:
                    continue
                t0 = time.perf_counter()
                out = plan_diffusion("pdm", scn, seed=0, model=model, options=opt)
                times.append(time.perf_counter() - t0)
                good = out.trajectories is not None and check_with_margins(
                    scn, out.trajectories).feasible
                ok.append(good)
                sample.append(good and out.info.get("first_start") == "sample")
                if good and X is not None:
                    lens.append(path_length(out.trajectories))
                    pp_lens.append(path_length(X))
            row = {"case": case, "checkpoint": ck, "denoise": (num / den) ** 0.5 if den else None,
                   "dm_entry": float(np.mean(entered)) if entered else None,
                   "dm_touch": float(np.mean(touched)) if touched else None}
            if not a.no_pdm:
                row.update(pdm_ok=float(np.mean(ok)), pdm_len_pp=sum(lens) / sum(pp_lens) if lens else None,
                           pdm_sample=float(np.mean(sample)), pdm_s=float(np.mean(times)))
            rows.append(row)
            print(json.dumps(row), flush=True)
    if a.json:
        Path(a.json).write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
