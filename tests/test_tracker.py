"""The tracker: the blended reference, the exact feedforward, and the tracking-error bound in MuJoCo."""
import numpy as np
import pytest

from controllers.tracker import (BLEND_S, FORCE_HEADROOM, TRACKING_ERROR_BOUND, Tracker,
                                 force_limit, tracking_error_bound)
from pdmsim.constraints import check
from pdmsim.execute import simulate
from pdmsim.scenario import Scenario

H_SIM = 0.002


def uturn_plan(vmax=1.0, dt=0.05):
    """One agent: out 4 steps at vmax, straight back (a full-speed U-turn), then a right angle."""
    s = vmax * dt
    pts = [[0.3, 0.3]]
    for d in [(1, 0)] * 4 + [(-1, 0)] * 4 + [(0, 1)] * 4 + [(1, 0)] * 4:
        pts.append([pts[-1][0] + s * d[0], pts[-1][1] + s * d[1]])
    return np.array([pts])


def random_full_speed_plans(n, horizon, vmax, dt, seed, lo=0.15, hi=0.85):
    """(n, horizon, 2) walks with every step exactly vmax*dt in a random direction, kept in a box."""
    rng = np.random.default_rng(seed)
    P = np.empty((n, horizon, 2))
    P[:, 0] = rng.uniform(lo, hi, (n, 2))
    for h in range(1, horizon):
        ang = rng.uniform(0, 2 * np.pi, n)
        step = vmax * dt * np.stack([np.cos(ang), np.sin(ang)], 1)
        nxt = P[:, h - 1] + step
        out = np.any((nxt < lo) | (nxt > hi), axis=1)
        nxt[out] = P[out, h - 1] - step[out]  # bounce back: also a full-speed U-turn
        P[:, h] = nxt
    return P


def scenario_for(P, dt, vmax, r=0.025, ws=((0, 0), (3, 3))):
    n, h, _ = P.shape
    return Scenario(name="trk", family="test", workspace=np.array(ws, float), horizon=h, dt=dt,
                    starts=P[:, 0].copy(), goals=P[:, -1].copy(), radii=np.full(n, r),
                    vmax=np.full(n, vmax))


# ------------------------------------------------------------------------------ the reference

def test_reference_rests_outside_the_plan():
    P = uturn_plan()
    tr = Tracker(P, 0.05, [1.0])
    for t, w in [(-1.0, P[0, 0]), (tr.duration + 1.0, P[0, -1])]:
        p, v, a = tr.reference(t)
        np.testing.assert_allclose(p[0], w, atol=1e-12)
        np.testing.assert_allclose(v, 0, atol=1e-12)
        np.testing.assert_allclose(a, 0, atol=1e-12)


def test_blend_deviation_is_dv_tau_over_8():
    """At a full-speed U-turn the blended path is vmax*tau/4 off the polyline, never more."""
    vmax, dt = 1.0, 0.05
    P = uturn_plan(vmax, dt)
    tr = Tracker(P, dt, [1.0])
    t = np.linspace(-0.1, tr.duration + 0.1, 20001)
    dev = np.linalg.norm(tr.reference(t)[0] - tr.polyline(t), axis=-1)
    assert dev.max() <= vmax * BLEND_S / 4 + 1e-12
    p_turn = tr.reference(4 * dt)[0]  # the U-turn waypoint: dv = 2 vmax
    assert np.linalg.norm(p_turn - P[0, 4]) == pytest.approx(2 * vmax * BLEND_S / 8, rel=1e-9)
    assert tr.blend == BLEND_S


def test_reference_derivatives_are_consistent():
    P = random_full_speed_plans(3, 12, 0.8, 0.1, seed=1)
    tr = Tracker(P, 0.1, np.ones(3))
    t = np.linspace(0.0, tr.duration, 40001)
    p, v, a = tr.reference(t)
    step = t[1] - t[0]
    # v is continuous (C1 path): no jump bigger than a_max * step
    assert np.abs(np.diff(v, axis=0)).max() <= np.abs(a).max() * step * 1.01
    # dp/dt = v: trapezoid rule, exact on v's linear pieces, off by <= |da| step / 8 at its kinks
    a_max = 2 * 0.8 / BLEND_S
    np.testing.assert_allclose(np.diff(p, axis=0) / step, 0.5 * (v[1:] + v[:-1]),
                               atol=2 * a_max * step / 8)
    # dv/dt = a, where a (piecewise constant) does not jump inside the step
    smooth = np.all(a[1:] == a[:-1], axis=(1, 2))
    assert smooth.mean() > 0.99
    np.testing.assert_allclose((np.diff(v, axis=0) / step)[smooth], a[1:][smooth], atol=1e-6)
    assert np.abs(a).max() <= a_max + 1e-9


def test_discrete_feedforward_is_exact_for_semi_implicit_euler():
    """q+ = q + h (v + h F/m): the schedule's F0 - kp q - kd v puts q on p_ref at every step."""
    P = random_full_speed_plans(4, 15, 1.0, 0.05, seed=2)
    mass = np.array([1.0, 2.0, 0.5, 1.3])
    tr = Tracker(P, 0.05, mass, sim_dt=H_SIM)
    t0 = tr.start_time
    times = t0 + H_SIM * np.arange(int((tr.duration + 0.1) / H_SIM))
    p_ref = tr.schedule(times)[0]
    q, v = P[:, 0].copy(), np.zeros((4, 2))
    err = 0.0
    for k, t in enumerate(times):
        err = max(err, np.abs(q - p_ref[k]).max())
        f = tr.control(t, q, v)
        v = v + H_SIM * f / mass[:, None]
        q = q + H_SIM * v
    assert err < 1e-10


def test_control_is_the_pd_for_small_errors_and_clips():
    P = uturn_plan()
    tr = Tracker(P, 0.05, [1.0], fmax=3.0, sim_dt=H_SIM)
    v = np.array([[0.2, -0.1]])
    for t in [0.0, 0.1, 0.2001]:
        p_ref, v_ref, a = tr.schedule(t)
        q = p_ref + np.array([[4e-4, -3e-4]])   # within the PD range (1.2 mm at 3 N)
        f = a + tr.kp * (p_ref - q) + tr.kd * (v_ref - v)   # unit mass
        np.testing.assert_allclose(tr.control(t, q, v), np.clip(f, -3, 3))
    assert np.abs(tr.control(0.1, q + 1.0, v)).max() == 3.0
    B = tr.feed(np.array([0.0, 0.1]))
    assert B.shape == (2, 1, 2)
    np.testing.assert_allclose(B[1], tr.feed(0.1))


def test_large_errors_ask_for_a_velocity_that_can_still_stop():
    """Beyond the PD range the correction asks for sqrt(2 a_c |e|), not kp |e| / kd."""
    tr = Tracker(np.full((1, 3, 2), 0.5), 0.1, [1.0], fmax=3.0, sim_dt=H_SIM)
    e = 0.1
    f = tr.control(10.0, np.array([[0.5 - e, 0.5]]), np.zeros((1, 2)))
    assert abs(f[0, 1]) < 1e-6 and f[0, 0] == 3.0
    need = tr.kd[0, 0] * np.sqrt(2 * tr.correction_accel[0, 0] * e)
    assert need < tr.kp[0, 0] * e
    v_ok = np.sqrt(2 * tr.correction_accel[0, 0] * e)  # moving at that speed: no force asked
    np.testing.assert_allclose(tr.control(10.0, np.array([[0.5 - e, 0.5]]), np.array([[v_ok, 0.0]])), 0, atol=1e-6)


def test_force_limit_covers_the_feedforward_of_a_feasible_plan():
    mass, vmax = np.array([1.0, 2.0]), np.array([1.0, 0.5])
    P = np.concatenate([random_full_speed_plans(1, 30, 1.0, 0.05, seed=3),
                        random_full_speed_plans(1, 30, 0.5, 0.05, seed=4)])
    tr = Tracker(P, 0.05, mass, sim_dt=H_SIM)
    _, _, a = tr.schedule(np.arange(-0.01, tr.duration + 0.01, H_SIM))
    need = (mass[:, None] * np.abs(a)).max(axis=(0, 2))
    assert np.all(need * FORCE_HEADROOM <= force_limit(mass, vmax) * (1 + 1e-9))


def test_bad_reference_shape():
    with pytest.raises(ValueError):
        Tracker(np.zeros((2, 1, 2)), 0.1, [1, 1])
    with pytest.raises(ValueError):
        Tracker(np.zeros((2, 5)), 0.1, [1, 1])


# ------------------------------------------------------------------------------ the bound in MuJoCo

@pytest.mark.parametrize("vmax,dt", [(1.0, 0.05), (1.0, 0.1), (0.5, 0.1)])
def test_tracking_error_bound_holds_in_mujoco(vmax, dt):
    """Full-speed random walks (U-turns and every corner angle) stay within the bound."""
    P = np.concatenate([uturn_plan(vmax, dt)[:, :15], random_full_speed_plans(3, 15, vmax, dt, seed=5)])
    P[0] += 1.5  # keep the U-turn agent away from the others
    scn = scenario_for(P, dt, vmax)
    rep = check(scn, P)
    assert rep.feasible, rep
    ex = simulate(scn, P)
    bound = tracking_error_bound(vmax, dt)
    assert ex.max_tracking_error <= bound <= TRACKING_ERROR_BOUND
    assert ex.max_tracking_error >= 0.5 * bound  # the bound is tight, not vacuous
    assert ex.max_servo_error < 1e-6             # MuJoCo follows the blended reference exactly
    assert ex.contacts == 0 and ex.goals_reached == 4
    assert TRACKING_ERROR_BOUND <= 0.003         # small: planners inflate radii by it


def test_plain_pd_without_feedforward_exceeds_the_bound():
    P = uturn_plan(1.0, 0.05)
    scn = scenario_for(P, 0.05, 1.0)
    ex = simulate(scn, P, tracker_kwargs={"feedforward": False})
    assert ex.max_tracking_error > 3 * TRACKING_ERROR_BOUND


def test_zero_gain_tracker_exceeds_the_bound():
    P = uturn_plan(1.0, 0.05)
    scn = scenario_for(P, 0.05, 1.0)
    ex = simulate(scn, P, tracker_kwargs={"feedforward": False, "kp": 0.0, "kd": 0.0})
    assert ex.max_tracking_error > 0.1  # never moves: the error is the plan's extent
    assert ex.goals_reached == 0


def test_longer_blend_exceeds_the_default_bound():
    """The bound is the blend's: a 5x longer window rounds the U-turn 5x more."""
    P = uturn_plan(1.0, 0.05)
    scn = scenario_for(P, 0.05, 1.0)
    ex = simulate(scn, P, tracker_kwargs={"blend_s": 5 * BLEND_S, "fmax": np.inf})
    assert ex.max_tracking_error > TRACKING_ERROR_BOUND
    assert ex.max_tracking_error <= tracking_error_bound(1.0, 0.05, 5 * BLEND_S)


# ------------------------------------------------------------------------------ with amax: realistic limits

def bang_bang_plans(n, vmax, amax, dt, seed, moves=14, lo=0.4, hi=2.6):
    """(n, H, 2) plans at both limits: from rest, every velocity change exactly amax dt in a
    random direction (clipped to the speed disc, which never lengthens it), then braking at
    amax to rest. Kept inside a box by turning the change towards the box centre."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        p, v = rng.uniform(1.2, 1.8, 2), np.zeros(2)
        pts = [p.copy()]
        for _k in range(moves):
            ang = rng.uniform(0, 2 * np.pi)
            dv = amax * dt * np.array([np.cos(ang), np.sin(ang)])
            if np.any(p < lo) or np.any(p > hi):
                dv = amax * dt * (1.5 - p) / np.linalg.norm(1.5 - p)
            v = v + dv
            sp = np.linalg.norm(v)
            if sp > vmax:
                v *= vmax / sp
            p = p + v * dt
            pts.append(p.copy())
        while np.linalg.norm(v) > 1e-12:  # brake at amax
            sp = np.linalg.norm(v)
            v = v * max(sp - amax * dt, 0.0) / sp
            p = p + v * dt
            pts.append(p.copy())
        out.append(np.array(pts))
    H = max(len(x) for x in out)
    return np.array([np.concatenate([x, np.repeat(x[-1:], H - len(x), 0)]) for x in out])


def limited_scenario(P, dt, vmax, amax, r=0.025):
    scn = scenario_for(P, dt, vmax, r=r)
    return Scenario(**{**scn.__dict__, "amax": np.full(len(P), amax)})


def test_amax_gives_the_dt_window_and_realistic_limits():
    mass = np.array([1.0, 1.0])
    amax = np.array([2.0, np.inf])
    assert tracking_error_bound(0.5, 0.1, amax=2.0) == pytest.approx(2.0 * 0.1 * 0.1 / 8 + 1e-4)
    # without amax: today's values exactly
    assert tracking_error_bound(0.5, 0.1, amax=np.inf) == pytest.approx(float(tracking_error_bound(0.5, 0.1)))
    np.testing.assert_allclose(force_limit(mass, 0.5, amax=amax),
                               [FORCE_HEADROOM * 2.0, FORCE_HEADROOM * 2 * 0.5 / BLEND_S])
    assert force_limit(mass, 0.5, amax=amax)[0] <= 3.0   # N: a 1 kg robot's realistic motor
    tr = Tracker(np.zeros((2, 5, 2)), 0.1, mass, amax=amax)
    np.testing.assert_allclose(tr.blend, [0.1, BLEND_S])
    assert tr.start_time == pytest.approx(-0.05)


def test_agents_with_different_windows_each_follow_their_own():
    """A team mixing windows (amax and none) gives every agent exactly the reference, schedule
    and polyline it gets tracked alone: the team's evaluation per window keeps them apart."""
    P = random_full_speed_plans(5, 12, 0.5, 0.1, seed=4)
    amax = np.array([2.0, np.inf, 2.0, np.inf, np.inf])
    team = Tracker(P, 0.1, 1.0, amax=amax, sim_dt=H_SIM)
    t = np.linspace(-0.1, 1.3, 97)
    grid = team.schedule_grid(-0.05, 400)
    for i in range(5):
        alone = Tracker(P[i:i + 1], 0.1, 1.0, amax=amax[i:i + 1], sim_dt=H_SIM)
        for a, b in zip(team.reference(t), alone.reference(t)):
            assert np.array_equal(a[:, i], b[:, 0])
        for a, b in zip(team.schedule(t), alone.schedule(t)):
            assert np.array_equal(a[:, i], b[:, 0])
        for a, b in zip(grid, alone.schedule_grid(-0.05, 400)):
            assert np.array_equal(a[:, i], b[:, 0])
        assert np.array_equal(team.polyline(t)[:, i], alone.polyline(t)[:, 0])
    assert not np.allclose(team.reference(t)[0][:, 0], Tracker(P[:1], 0.1, 1.0, sim_dt=H_SIM).reference(t)[0][:, 0])
    # the grid in blocks is the grid
    blocks = list(team.schedule_blocks(-0.05, 400, block=7))
    assert [b[0] for b in blocks] == list(range(0, 400, 7)) and blocks[-1][1] == 400
    for j in range(3):
        assert np.array_equal(np.concatenate([b[2 + j] for b in blocks]), grid[j])


@pytest.mark.parametrize("vmax,amax,seed", [(0.5, 2.0, 0), (0.5, 2.0, 1), (1.0, 4.0, 2), (0.5, 1.0, 3)])
def test_tracking_error_bound_holds_in_mujoco_at_both_limits(vmax, amax, seed):
    dt = 0.1
    P = bang_bang_plans(3, vmax, amax, dt, seed)
    P += np.array([[[-0.9, 0.0]], [[0.0, 0.0]], [[0.9, 0.0]]])  # apart: no contacts
    scn = limited_scenario(P, dt, vmax, amax)
    rep = check(scn, P)
    assert rep.feasible and rep.constraints["acceleration"] == 3 * scn.horizon, rep.details
    acc = np.linalg.norm(np.diff(np.concatenate([P[:, :1], P, P[:, -1:]], 1), 2, axis=1), axis=-1)
    assert acc.max() >= 0.999 * amax * dt ** 2          # at the limit, not inside it
    ex = simulate(scn, P)
    bound = tracking_error_bound(vmax, dt, amax=amax)
    assert np.all(ex.tracking_bounds == pytest.approx(bound))
    assert ex.max_tracking_error <= bound
    assert ex.max_tracking_error >= 0.5 * bound          # tight, not vacuous
    assert ex.max_servo_error < 1e-6
    # the motors are realistic and suffice: the feedforward needs m amax, the limit is 1.5x that
    np.testing.assert_allclose(ex.force_limit, FORCE_HEADROOM * ex.world.mass * amax)
    assert ex.max_force_ratio <= 1 / FORCE_HEADROOM + 1e-6
    assert ex.max_force_ratio >= 0.9 / FORCE_HEADROOM
    assert ex.ok and ex.causes == [] and ex.goals_reached == 3


def test_a_plan_that_breaks_amax_is_followed_late():
    """The negative control: a full-speed U-turn keeps vmax but not amax; the motors saturate,
    the robot falls behind its plan, and the run reports it lost."""
    vmax, amax, dt = 0.5, 2.0, 0.1
    P = uturn_plan(vmax, dt)
    P[0] += 0.5
    scn = limited_scenario(P, dt, vmax, amax)
    rep = check(scn, P)
    assert rep.violations["velocity"] == 0 and rep.violations["acceleration"] > 0
    ex = simulate(scn, P)
    assert ex.max_force_ratio == pytest.approx(1.0)     # saturated
    assert ex.max_tracking_error > 3 * tracking_error_bound(vmax, dt, amax=amax)
    assert ex.lost.tolist() == [True] and not ex.ok
    assert any(c.startswith("lost plan: agent 0") for c in ex.causes)
    assert ex.goals_reached == 1                         # it gets there in the end, late
