"""How well a checkpoint denoises its own held-out instances, per noise level.

Usage: python scripts/eval_denoiser.py [CHECKPOINT] [--instances K] [--seed S]

Rebuilds the checkpoint's held-out split (its datasets, seed and --val-fraction from its meta),
noises K held-out instances at each sigma (unit coordinates) with seeded noise, and prints the RMS
error of D(x; sigma) against the clean trajectory and, for scale, of the straight start-goal line,
both in metres (for the default 1 m workspace a unit is 0.5 m), by agent-count bucket, beside
the noise's own RMS (what D(x) = x would score).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from planners.diffusion.checkpoint import DEFAULT_CHECKPOINT, load_checkpoint  # noqa: E402
from planners.diffusion.data import load_training_set, make_batch, split, to_unit  # noqa: E402
from planners.diffusion.frame import frame_of_workspace  # noqa: E402

SIGMAS = (0.002, 0.01, 0.05, 0.2, 0.5, 1.0, 2.0)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("checkpoint", nargs="?", default=str(DEFAULT_CHECKPOINT))
    ap.add_argument("--instances", type=int, default=60)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    torch.set_num_threads(1)
    model, meta = load_checkpoint(a.checkpoint)
    args = meta.get("arguments", {})
    items, _ = load_training_set([d["path"] for d in meta["datasets"]], model.horizon)
    _, val = split(items, args.get("val_fraction", 0.05), args.get("seed", 0))
    rng = np.random.default_rng(a.seed)
    val = [val[k] for k in sorted(rng.choice(len(val), min(a.instances, len(val)), replace=False))]
    gen = torch.Generator().manual_seed(a.seed)
    print(f"{a.checkpoint}: {meta['steps']} steps, held-out loss {meta['val_loss']:.4f}; "
          f"{len(val)} held-out instances; RMS error [m] of D(x; sigma) (straight line in brackets)")
    buckets = sorted({int(np.ceil(np.log2(it.n_agents))) for it in val})
    print("sigma  noise[m]  " + "  ".join(f"N<={2**b:<3d}".rjust(16) for b in buckets))
    with torch.no_grad():
        for s in SIGMAS:
            cells = []
            for b in buckets:
                err = line_err = count = 0.0
                for it in val:
                    if int(np.ceil(np.log2(it.n_agents))) != b:
                        continue
                    x0, cond = make_batch([to_unit(it, it.sample)])
                    x = x0 + s * torch.randn(x0.shape, generator=gen)
                    d = model(x, torch.tensor([s]), cond)
                    scale = frame_of_workspace(it.workspace).scale
                    err += float(((d - x0) ** 2).sum()) * scale**2
                    line_err += float(((cond.straight_line(model.horizon) - x0) ** 2).sum()) * scale**2
                    count += x0[0].numel() / 2
                cells.append(f"{np.sqrt(err / count):.4f} ({np.sqrt(line_err / count):.3f})".rjust(16))
            noise = s * frame_of_workspace(val[0].workspace).scale * np.sqrt(2)  # 2-D RMS of the noise
            print(f"{s:<6g} {noise:8.4f}  " + "  ".join(cells))


if __name__ == "__main__":
    main()
