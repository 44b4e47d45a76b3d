"""The annealed Langevin loop and its noise levels, on a denoiser whose answer is known."""
import numpy as np
import pytest
import torch

from planners.diffusion.langevin import Schedule, annealed_langevin, noise_levels

MU, S0 = 0.3, 0.05  # a Gaussian N(MU, S0^2) per coordinate


def gaussian_denoiser(x, sigma):
    """The exact D(x; sigma) = E[x0 | x] for x0 ~ N(MU, S0^2), x = x0 + sigma n."""
    return (S0**2 * x + sigma**2 * MU) / (S0**2 + sigma**2)


def test_noise_levels_are_geometric_from_max_to_min():
    s = np.array(noise_levels(2.0, 0.002, 7))
    assert s[0] == pytest.approx(2.0) and s[-1] == pytest.approx(0.002)
    np.testing.assert_allclose(s[1:] / s[:-1], (0.001) ** (1 / 6))
    assert noise_levels(2.0, 0.002, 1) == (0.002,)
    with pytest.raises(ValueError):
        noise_levels(0.001, 0.002, 3)
    with pytest.raises(ValueError):
        Schedule((0.1, 0.2), 1, 0.5)  # not decreasing
    with pytest.raises(ValueError):
        Schedule((0.2, 0.1), 0, 0.5)


def test_long_chain_samples_the_target_distribution():
    # With enough steps per level the chain's law is the data's: mean MU, spread S0 (the
    # final denoising shrinks it by S0^2 / (S0^2 + sigma_min^2), negligible here).
    sched = Schedule(noise_levels(2.0, 0.002, 20), 10, 0.5)
    g = torch.Generator().manual_seed(0)
    x = 2.0 * torch.randn((4000, 1, 2, 2), generator=g)
    y, trace = annealed_langevin(gaussian_denoiser, x, sched, g)
    assert trace.network_calls == 20 * 10 + 1
    assert float(y.mean()) == pytest.approx(MU, abs=0.005)
    assert float(y.std()) == pytest.approx(S0, rel=0.08)


def test_short_chain_is_over_dispersed_but_centred():
    # The default-sized budget (tens of steps) does not mix fully: measured, not assumed.
    sched = Schedule(noise_levels(2.0, 0.002, 10), 2, 0.5)
    g = torch.Generator().manual_seed(1)
    y, _ = annealed_langevin(gaussian_denoiser, 2.0 * torch.randn((4000, 1, 2, 2), generator=g), sched, g)
    assert float(y.mean()) == pytest.approx(MU, abs=0.02)
    assert S0 < float(y.std()) < 3 * S0


def test_seed_fixes_the_run_and_step_functions_see_every_level_then_the_final():
    sched = Schedule(noise_levels(1.0, 0.01, 4), 3, 0.4)
    seen = []

    def record(x, level, sigma):
        seen.append((level, sigma))
        return x

    def run(seed):
        g = torch.Generator().manual_seed(seed)
        x0 = torch.randn((3, 2, 8, 2), generator=g)
        return annealed_langevin(gaussian_denoiser, x0, sched, g, [record])[0]

    a, b, c = run(7), run(7), run(8)
    assert torch.equal(a, b)
    assert not torch.allclose(a, c)
    levels = [lv for lv, _ in seen[: 4 * 3 + 1]]
    assert levels == [0] * 3 + [1] * 3 + [2] * 3 + [3] * 3 + [-1]
    assert seen[12][1] == pytest.approx(0.01)


def test_settle_puts_dwells_on_the_endpoints_and_leaves_motion_alone():
    from planners.diffusion.conditioning import conditioning_from_scenario
    from pdmsim.plan_metrics import turn_backs
    from planners.diffusion.settle import settle
    from pdmsim.scenario import Scenario

    scn = Scenario("rest", "test", np.array([[0.0, 0.0], [1.0, 1.0]]), 32, 0.1,
                   np.array([[0.2, 0.2], [0.2, 0.8]]), np.array([[0.8, 0.2], [0.8, 0.8]]),
                   np.full(2, 0.025), np.full(2, 0.5)).validate()
    rng = np.random.default_rng(0)
    P = scn.straight_line()
    P[:, :24] = scn.starts[:, None] + (scn.goals - scn.starts)[:, None] * np.linspace(0, 1, 24)[None, :, None]
    P[:, 24:] = scn.goals[:, None]  # arrives at waypoint 23, then dwells
    P[:, 20:-1] += 0.001 * rng.standard_normal((2, 11, 2))  # the sampler's residual noise
    P[1, 1:4] = scn.starts[1] + 0.001 * rng.standard_normal((3, 2))  # agent 1 dwells at its start
    assert turn_backs(P, scn.goals).min() >= 3  # dithering at the goal
    cond, frame = conditioning_from_scenario(scn)
    x = torch.as_tensor(frame.to_unit(P), dtype=torch.float32)[None]
    Q = frame.to_metres(settle(x, cond)[0].double().numpy())
    assert turn_backs(Q, scn.goals).max() == 0 and turn_backs(Q, scn.starts).max() == 0
    np.testing.assert_allclose(Q[:, 24:], np.broadcast_to(scn.goals[:, None], (2, 8, 2)), atol=1e-6)
    np.testing.assert_allclose(Q[1, :4], np.broadcast_to(scn.starts[1], (4, 2)), atol=1e-6)
    # waypoints in motion (farther than eps from both endpoints) are untouched
    np.testing.assert_allclose(Q[:, 4:20], P[:, 4:20], atol=1e-6)
