"""The denoiser's structure: agent equivariance, masks, pinned endpoints, frames, resampling."""
import numpy as np
import pytest
import torch

from pdmsim.errors import InputError
from pdmsim.scenario import Scenario
from planners.diffusion.conditioning import (TOKEN_DIM, Conditioning, collate, conditioning_from_scenario,
                                            resample_time)
from planners.diffusion.denoiser import Denoiser, ModelConfig
from planners.diffusion.frame import frame_of
from planners.diffusion.score_net import NetConfig, widen_token_weights

TINY = ModelConfig(horizon=16, sigma_data=0.3, net=NetConfig(channels=(8, 8, 16), emb=16, heads=2, groups=4))


def random_cond(gen, b, n, m):
    r = lambda *s: torch.rand(*s, generator=gen)  # noqa: E731
    return Conditioning(starts=r(b, n, 2) * 2 - 1, goals=r(b, n, 2) * 2 - 1, radii=0.02 + 0.05 * r(b, n),
                        steps=0.05 + 0.1 * r(b, n), agent_mask=torch.ones(b, n, dtype=torch.bool),
                        obstacles=torch.cat([r(b, m, 2) * 2 - 1, 0.05 + 0.1 * r(b, m, 1)], -1),
                        obstacle_mask=torch.ones(b, m, dtype=torch.bool))


def perturbed_model(seed=0):
    """A tiny model with random (non-zero) weights everywhere, so that every path matters."""
    torch.manual_seed(seed)
    model = Denoiser(TINY)
    with torch.no_grad():
        for p in model.parameters():
            p.add_(0.1 * torch.randn_like(p))
    return model.eval()


def permuted(cond, perm):
    return Conditioning(cond.starts[:, perm], cond.goals[:, perm], cond.radii[:, perm], cond.steps[:, perm],
                        cond.agent_mask[:, perm], cond.obstacles, cond.obstacle_mask)


@pytest.mark.parametrize("n,m", [(5, 3), (4, 0), (1, 2)])
def test_permuting_agents_permutes_the_output(n, m):
    gen = torch.Generator().manual_seed(1)
    model = perturbed_model()
    cond = random_cond(gen, 2, n, m)
    x = cond.straight_line(16) + 0.3 * torch.randn(2, n, 16, 2, generator=gen)
    sigma = torch.tensor([0.05, 1.0])
    perm = torch.randperm(n, generator=gen)
    with torch.no_grad():
        d = model(x, sigma, cond)
        d_perm = model(x[:, perm], sigma, permuted(cond, perm))
    assert d.shape == (2, n, 16, 2)
    assert torch.isfinite(d).all()
    torch.testing.assert_close(d_perm, d[:, perm], atol=2e-5, rtol=1e-4)
    # the agents interact: moving one agent changes another's denoised path
    if n > 1:
        x2 = x.clone()
        x2[:, 0, 1:-1] += 0.2
        with torch.no_grad():
            assert not torch.allclose(model(x2, sigma, cond)[:, 1], d[:, 1])


def test_padded_agents_and_obstacles_change_nothing():
    gen = torch.Generator().manual_seed(2)
    model = perturbed_model(1)
    small = random_cond(gen, 1, 3, 2)
    big = random_cond(gen, 1, 5, 4)  # a second instance with more agents and obstacles
    batch = collate([small, big])
    assert batch.agent_mask.tolist() == [[True] * 3 + [False] * 2, [True] * 5]
    x_small = small.straight_line(16) + 0.2 * torch.randn(1, 3, 16, 2, generator=gen)
    x_big = big.straight_line(16) + 0.2 * torch.randn(1, 5, 16, 2, generator=gen)
    x = torch.cat([torch.cat([x_small, 5.0 * torch.ones(1, 2, 16, 2)], 1), x_big])  # junk in padding
    sigma = torch.tensor([0.3, 0.3])
    with torch.no_grad():
        alone = model(x_small, sigma[:1], small)
        padded = model(x, sigma, batch)
    torch.testing.assert_close(padded[0, :3], alone[0], atol=2e-5, rtol=1e-4)
    torch.testing.assert_close(padded[0, 3:], batch.straight_line(16)[0, 3:])


def test_endpoints_are_pinned_and_horizon_is_checked():
    gen = torch.Generator().manual_seed(3)
    model = perturbed_model()
    cond = random_cond(gen, 1, 2, 1)
    x = torch.randn(1, 2, 16, 2, generator=gen)
    with torch.no_grad():
        d = model(x, 0.5, cond)
        s = model.score(x, 0.5, cond)
    assert torch.equal(d[:, :, 0], cond.starts) and torch.equal(d[:, :, -1], cond.goals)
    torch.testing.assert_close(s, (d - x) / 0.25)
    with pytest.raises(InputError, match="horizon 16"):
        model(torch.zeros(1, 2, 12, 2), 0.5, cond)


def test_frame_and_conditioning_of_a_scenario():
    scn = Scenario(name="t", family="t", workspace=np.array([[1.0, 2.0], [3.0, 3.0]]), horizon=16, dt=0.1,
                   starts=np.array([[1.5, 2.5], [2.5, 2.5]]), goals=np.array([[2.5, 2.5], [1.5, 2.5]]),
                   radii=np.array([0.1, 0.2]), vmax=np.array([1.0, 2.0]),
                   obstacle_centers=np.array([[2.0, 2.9]]), obstacle_radii=np.array([0.05]))
    f = frame_of(scn)
    assert f.scale == 1.0 and np.allclose(f.center, [2.0, 2.5])
    assert np.allclose(f.to_unit(scn.workspace), [[-1.0, -0.5], [1.0, 0.5]])
    assert np.allclose(f.to_metres(f.to_unit(scn.starts)), scn.starts)
    cond, f2 = conditioning_from_scenario(scn, batch=3)
    assert cond.starts.shape == (3, 2, 2) and cond.obstacles.shape == (3, 1, TOKEN_DIM)
    assert torch.allclose(cond.steps[0], torch.tensor([0.1, 0.2]))
    assert torch.allclose(cond.obstacles[0, 0, :3], torch.tensor([0.0, 0.4, 0.05]))
    assert not cond.obstacles[0, 0, 3:].any()  # a cylinder fills the bounding disc only
    t = f2.to_metres(torch.zeros(2))
    assert torch.allclose(t, torch.tensor([2.0, 2.5], dtype=t.dtype))


def test_resample_time_keeps_endpoints_and_lines():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(3, 64, 2))
    for h in (16, 64, 101):
        y = resample_time(x, h)
        assert y.shape == (3, h, 2)
        assert np.array_equal(y[:, 0], x[:, 0]) and np.array_equal(y[:, -1], x[:, -1])
    line = np.linspace(0, 1, 64)[None, :, None] * np.ones((1, 1, 2))
    assert np.allclose(resample_time(line, 33), np.linspace(0, 1, 33)[None, :, None])
    back = resample_time(resample_time(torch.as_tensor(x), 127), 64)  # 127 = 2*64-1 holds every sample
    assert torch.allclose(back, torch.as_tensor(x))


def test_widened_token_weights_keep_the_outputs_and_new_fields_then_count():
    """A network that read (cx, cy, rho) only, widened to every token field with zero weights,
    computes the same; once the new weights are non-zero, box fields change the output."""
    torch.manual_seed(0)
    old_cfg = ModelConfig(horizon=16, sigma_data=0.3, net=NetConfig(channels=(16, 16, 16), emb=32, token_dim=3))
    old = Denoiser(old_cfg).eval()
    for p in old.parameters():  # the output layer starts at zero: give every weight a value
        p.data.normal_(0.0, 0.2)
    net, sd = widen_token_weights(old_cfg.net, old.state_dict())
    assert net.token_dim == TOKEN_DIM and NetConfig.from_dict({"channels": [8, 8, 8]}).token_dim == 3
    new = Denoiser(ModelConfig(horizon=16, sigma_data=0.3, net=net)).eval()
    new.load_state_dict(sd)
    scn = Scenario(name="t", family="t", workspace=np.array([[0.0, 0.0], [1.0, 1.0]]), horizon=16, dt=0.1,
                   starts=np.array([[0.1, 0.5], [0.9, 0.5]]), goals=np.array([[0.9, 0.5], [0.1, 0.5]]),
                   radii=np.array([0.05, 0.05]), vmax=np.array([1.0, 1.0]),
                   obstacle_centers=np.array([[0.5, 0.6]]), obstacle_radii=np.array([0.1]))
    cond, _ = conditioning_from_scenario(scn)
    x = cond.straight_line(16) + 0.05 * torch.randn(1, 2, 16, 2)
    with torch.no_grad():
        torch.testing.assert_close(new(x, 0.3, cond), old(x, 0.3, cond), rtol=0, atol=1e-6)
        new.net.obstacle_mlp[0].weight.data[:, 3:].normal_(0.0, 0.5)
        boxed = Conditioning(**{**cond.__dict__, "obstacles": cond.obstacles.clone()})
        boxed.obstacles[0, 0, 3:6] = torch.tensor([1.0, 0.1, 0.05])
        assert (new(x, 0.3, boxed) - new(x, 0.3, cond)).abs().max() > 1e-4


def test_obstacle_features_measure_boxes_and_movers_as_they_are():
    """The nearest-obstacle gaps: a box's signed distance (not its bounding disc) and a moving
    cylinder's distance where it is at each waypoint's time; a cylinder's as before."""
    from pdmsim.generators import generate
    from pdmsim.geometry import box_signed_distance, mover_positions
    from planners.diffusion.token_geometry import obstacle_offsets

    for family in ("rooms", "crossing"):
        scn = generate(family, seed=4)
        cond, frame = conditioning_from_scenario(scn)
        x = scn.straight_line()  # (N, H, 2) [m]
        direction, gap = obstacle_offsets(torch.as_tensor(frame.to_unit(x), dtype=torch.float32)[None],
                                          cond.obstacles)
        gap = frame.length_to_metres(gap[0].double().numpy())  # (N, H, M) [m]
        m, nb = scn.n_obstacles, scn.n_boxes
        disc = np.linalg.norm(x[:, :, None] - scn.obstacle_centers, axis=-1) - scn.obstacle_radii
        assert np.allclose(gap[..., :m], disc, atol=1e-5)
        if nb:
            sdf = box_signed_distance(x.reshape(-1, 2), scn.boxes).reshape(*x.shape[:2], nb)
            assert np.allclose(gap[..., m:m + nb], sdf, atol=1e-5)
        if scn.n_movers:
            # exact at the token's sample times (waypoints 0, 3, ..., 63 of H = 64), within
            # the linear interpolation's error between them (a turn: speed x 0.15 s)
            t = np.arange(scn.horizon) * scn.dt
            c = mover_positions(scn.mover_paths, t)  # (H, V, 2)
            true = np.linalg.norm(x[:, :, None] - c[None], axis=-1) - scn.mover_radii
            on = list(range(0, 64, 3))
            assert np.allclose(gap[:, on, m + nb:], true[:, on], atol=1e-5)
            assert np.abs(gap[..., m + nb:] - true).max() < 0.25 * 0.15 + 1e-6
            assert np.abs(gap[..., m + nb:] - true).max() > 1e-4  # the mover does move
        assert np.allclose(np.linalg.norm(direction[0].numpy(), axis=-1), 1.0, atol=1e-4)
