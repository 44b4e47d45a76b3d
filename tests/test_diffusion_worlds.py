"""The diffusion planners on worlds with boxes and moving cylinders: PDM's plans pass the
referee, GDM's penalty covers boxes and movers with the projection's rows."""
from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from pdmsim.cli import main
from pdmsim.constraints import check
from pdmsim.generators import generate
from pdmsim.scenario import save_scenario
from planners.diffusion.frame import frame_of
from planners.diffusion.guidance import Penalty


@pytest.mark.parametrize("family", ["warehouse", "crossing"])
def test_pdm_plans_a_box_or_mover_map_that_check_passes(tmp_path, capsys, family):
    scn = generate(family, seed=11)
    assert not check(scn, scn.straight_line()).feasible  # the boxes or the movers are in the way
    s, p = tmp_path / "s.json", tmp_path / "p.json"
    save_scenario(scn, s)
    # a generous hard stop: the plan, not the machine's load, is under test
    assert main(["plan", str(s), "--method", "pdm", "-o", str(p), "--time-limit", "300", "--no-progress"]) == 0
    capsys.readouterr()
    assert main(["check", str(s), str(p), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["feasible"]


def _unit(scn, X):
    return torch.as_tensor(frame_of(scn).to_unit(X), dtype=torch.float64)[None]


@pytest.mark.parametrize("family, term", [("warehouse", "agent_box"), ("rooms", "agent_box"),
                                          ("crossing", "agent_mover")])
def test_guidance_penalises_boxes_and_movers_and_its_gradient_descends(family, term):
    scn = generate(family, seed=2)
    pen = Penalty.of(scn, frame_of(scn))
    x = _unit(scn, scn.straight_line())
    f0 = float(pen.terms(x)[term])
    assert f0 > 0
    with torch.enable_grad():
        y = x.clone().requires_grad_(True)
        (g,) = torch.autograd.grad(pen.terms(y)[term].sum(), y)
    # the rows' pull points where the penalty falls: it agrees with the finite-difference
    # gradient (which also turns the normals) in direction, and a small step lowers it
    rng = np.random.default_rng(0)
    hit = torch.nonzero(g.abs() > 1e-4)
    fd, gs = [], []
    for b, n, h, c in hit[rng.choice(len(hit), min(40, len(hit)), replace=False)].tolist():
        e = torch.zeros_like(x)
        e[b, n, h, c] = 1e-6
        fd.append((float(pen.terms(x + e)[term]) - float(pen.terms(x - e)[term])) / 2e-6)
        gs.append(float(g[b, n, h, c]))
    fd, gs = np.array(fd), np.array(gs)
    assert fd @ gs / np.linalg.norm(fd) / np.linalg.norm(gs) > 0.9
    assert float(pen.terms(x - 1e-3 * g)[term]) < f0


def test_descent_on_the_penalty_pushes_the_plans_out_of_the_shelves():
    # what GDM does between denoising steps, here alone: the box term falls to a fraction
    # (a penalty has no guarantee: agents aimed through a long shelf can stall against it)
    scn = generate("warehouse", seed=2)
    pen = Penalty.of(scn, frame_of(scn), buffer=0.1)
    line = _unit(scn, scn.straight_line())
    x = line.clone()
    first = float(pen.terms(x)["agent_box"])
    for _ in range(300):
        x = x - 0.05 * pen.gradient(x)
        x[:, :, 0], x[:, :, -1] = line[:, :, 0], line[:, :, -1]
    assert float(pen.terms(x)["agent_box"]) < 0.3 * first
