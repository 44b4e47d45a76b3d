"""The network's nearest-agent features from a KD-tree equal those from all pairs (score_net)."""
import numpy as np
import pytest
import torch

import planners.diffusion.score_net as SN
from planners.diffusion.agent_neighbours import candidates
from planners.diffusion.conditioning import Conditioning, collate
from planners.diffusion.denoiser import Denoiser

from test_score_net import TINY, perturbed_model  # noqa: F401 - the tiny model of the structure tests


def _cond(gen, n, m=3):
    r = lambda *s: torch.rand(*s, generator=gen)  # noqa: E731
    return Conditioning(starts=r(1, n, 2) * 2 - 1, goals=r(1, n, 2) * 2 - 1, radii=0.01 + 0.04 * r(1, n),
                        steps=0.05 + 0.1 * r(1, n), agent_mask=torch.ones(1, n, dtype=torch.bool),
                        obstacles=torch.cat([r(1, m, 2) * 2 - 1, 0.05 + 0.1 * r(1, m, 1)], -1),
                        obstacle_mask=torch.ones(1, m, dtype=torch.bool))


def _both(x, cond, monkeypatch):
    out = []
    for limit in (10**9, 1):  # all pairs, then the KD-tree's candidates
        monkeypatch.setattr(SN, "NEIGHBOUR_AGENTS", limit)
        out.append(SN.geometry_features(x, cond))
    return out


@pytest.mark.parametrize("sigma", [0.0, 0.05, 0.5])
def test_tree_candidates_give_the_features_of_all_pairs(sigma, monkeypatch):
    gen = torch.Generator().manual_seed(3)
    batch = collate([_cond(gen, 30), _cond(gen, 40)])  # the first padded with 10 agents
    x = batch.straight_line(16) + sigma * torch.randn(2, 40, 16, 2, generator=gen)
    x[0, 30:] = 7.0  # junk where the padding is
    cand = candidates(x.transpose(1, 2).double().numpy(), batch.radii.double().numpy(),
                      batch.agent_mask.numpy(), SN.K_AGT)
    assert cand is not None  # the tree's branch is the one compared
    assert not np.isin(np.arange(30, 40), cand[0]).any()  # padded agents are nobody's neighbour
    dense, tree = _both(x, batch, monkeypatch)
    assert torch.equal(dense, tree)


def test_a_far_agent_of_large_radius_falls_back_to_all_pairs(monkeypatch):
    gen = torch.Generator().manual_seed(4)
    cond = _cond(gen, 20)
    cond.radii[0, 0] = 0.9  # far from everyone by centre distance, yet the nearest by clearance
    x = cond.straight_line(8) + 0.05 * torch.randn(1, 20, 8, 2, generator=gen)
    x[0, 0] = torch.tensor([3.0, 3.0])
    assert candidates(x.transpose(1, 2).double().numpy(), cond.radii.double().numpy(),
                      cond.agent_mask.numpy(), SN.K_AGT) is None
    dense, tree = _both(x, cond, monkeypatch)
    assert torch.equal(dense, tree)


def test_the_network_output_does_not_depend_on_the_branch(monkeypatch):
    gen = torch.Generator().manual_seed(5)
    model = perturbed_model(2)
    cond = _cond(gen, 24)
    x = cond.straight_line(16) + 0.1 * torch.randn(1, 24, 16, 2, generator=gen)
    out = []
    for limit in (10**9, 1):
        monkeypatch.setattr(SN, "NEIGHBOUR_AGENTS", limit)
        with torch.no_grad():
            out.append(model(x, torch.tensor([0.2]), cond))
    assert torch.equal(out[0], out[1])
    assert isinstance(model, Denoiser)



def test_fused_attention_across_agents_is_the_modules_own(monkeypatch):
    """From FLEET_AGENTS agents on the attention across agents runs as one fused kernel: the
    same outputs as nn.MultiheadAttention to float rounding, padded agents still ignored."""
    gen = torch.Generator().manual_seed(6)
    model = perturbed_model(3)
    first = _cond(gen, 20)
    batch = collate([first, _cond(gen, 26)])  # the first padded with 6 agents
    x = batch.straight_line(16) + 0.1 * torch.randn(2, 26, 16, 2, generator=gen)
    x[0, 20:] = 4.0  # junk where the padding is
    sigma = torch.tensor([0.2, 0.05])
    out = []
    for limit in (10**9, 1):  # the module's masked attention, then the fused kernel
        monkeypatch.setattr(SN, "FLEET_AGENTS", limit)
        with torch.no_grad():
            out.append(model(x, sigma, batch))
    alone = model(x[:1, :20], sigma[:1], first)  # fused too: the padded instance on its own
    assert not torch.equal(out[0], out[1])  # another kernel ran ...
    torch.testing.assert_close(out[1], out[0], atol=1e-6, rtol=1e-5)  # ... with the same arithmetic
    torch.testing.assert_close(out[1][0, :20], alone[0].detach(), atol=2e-5, rtol=1e-4)


@pytest.mark.parametrize("sigma", [0.002, 0.02])
def test_guidance_from_near_pairs_is_the_all_pairs_one(sigma, monkeypatch):
    """From FLEET_AGENTS agents on the penalty sums only the pairs near enough to violate
    anything: the same terms and gradient as all pairs, from fewer pairs."""
    import planners.diffusion.guidance as G
    from pdmsim.generators import generate
    from planners.diffusion.frame import frame_of

    scn = generate("agent-dense", seed=910_007, n_agents=48, n_obstacles=12)
    frame = frame_of(scn)
    pen = G.Penalty.of(scn, frame, dtype=torch.float64, buffer=0.1)
    rng = np.random.default_rng(1)
    P = scn.straight_line() + sigma * rng.standard_normal((scn.n_agents, scn.horizon, 2))
    x = torch.as_tensor(frame.to_unit(P))[None].repeat(2, 1, 1, 1)
    x[1, :, 1:-1] += 0.01  # a second sample of the batch, elsewhere
    out = []
    for limit in (10**9, 1):
        monkeypatch.setattr(G, "FLEET_AGENTS", limit)
        out.append((pen.terms(x), pen.gradient(x)))
    (dense, g_dense), (near, g_near) = out
    (i, _), (a, _) = pen._near(x)
    assert 0 < len(i) < 48 * 47 // 2 and 0 < len(a) < 48 * scn.n_obstacles  # fewer pairs ...
    for term in dense:  # ... the same sums
        torch.testing.assert_close(near[term], dense[term], rtol=1e-12, atol=1e-15)
    assert float(dense["agent_agent"].sum()) > 0 and float(dense["agent_obstacle_between"].sum()) > 0
    torch.testing.assert_close(g_near, g_dense, rtol=1e-12, atol=1e-15)
