"""Tests the shipped network must carry: on seeded instances no training set holds, the shipped
checkpoint does what only a trained model does, and the same assertion run on a zero-score
model (D(x) = x) and on an untrained one (the checkpoint's config, fresh weights) fails.

Instances: ``generate(family, seed=7_400_000 + k)`` (training builds draw 63-bit seeds from
``pdmsim.dataset.instance_seed``; benchmarks use 7_000_000 + k).
"""
import numpy as np
import pytest
import torch

from pdmsim.generators import generate
from planners.classical.prioritized import plan_prioritized
from planners.diffusion.conditioning import conditioning_from_scenario
from planners.diffusion.denoiser import Denoiser, ZeroScore
from planners.diffusion.sample import load_model, plan_diffusion

SEEDS = [7_400_000 + k for k in range(4)]


@pytest.fixture(scope="module")
def models():
    shipped, _, _ = load_model(None)
    torch.manual_seed(0)
    untrained = Denoiser(shipped.config).eval()
    for p in untrained.net.out.parameters():  # the output layer starts at zero: let it speak
        torch.nn.init.normal_(p, 0.0, 0.02)
    return {"shipped": shipped, "zero-score": ZeroScore(shipped), "untrained": untrained}


@pytest.fixture(scope="module")
def solved():
    """(scenario, the prioritized planner's plan) of each unseen obstacle-dense instance."""
    out = []
    for s in SEEDS:
        scn = generate("obstacle-dense", seed=s)
        res = plan_prioritized(scn, seed=s, time_limit=30.0)
        assert res.solved, res.stats
        out.append((scn, res.trajectories))
    return out


def denoising_gain(model, solved, sigma: float = 0.5) -> float:
    """RMS error of D(x0 + sigma n; sigma) over that of the straight line (the best guess of a
    plan that knows nothing of the map), interior waypoints, over the instances."""
    err = line_err = 0.0
    g = torch.Generator().manual_seed(0)
    for scn, X in solved:
        cond, frame = conditioning_from_scenario(scn)
        x0 = torch.as_tensor(frame.to_unit(X), dtype=torch.float32)[None]
        x = x0 + sigma * torch.randn(x0.shape, generator=g)
        with torch.no_grad():
            d = model(x, torch.tensor(sigma), cond)
        line = cond.straight_line(x0.shape[2])
        err += float((d - x0)[:, :, 1:-1].square().sum())
        line_err += float((line - x0)[:, :, 1:-1].square().sum())
    return (err / line_err) ** 0.5



def test_shipped_model_denoises_unseen_plans_far_better_than_the_straight_line(models, solved):
    gains = {name: denoising_gain(m, solved) for name, m in models.items()}
    assert gains["shipped"] < 0.5, gains  # what training achieves
    assert gains["zero-score"] >= 0.5 and gains["untrained"] >= 0.5, gains  # the controls fail it
