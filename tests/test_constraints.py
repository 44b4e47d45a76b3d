"""`check` against hand-computed cases: each constraint class, and collisions between waypoints."""
import numpy as np
import pytest

from pdmsim.constraints import (check, closest_approach, continuous_penetrations, near_agent_pairs,
                                near_obstacle_pairs, pair_indices, path_length)
from pdmsim.scenario import Scenario
from conftest import scenario_dict


def scn(**over):
    return Scenario.from_dict(scenario_dict(**over))


def test_closest_approach_cases():
    d, t = closest_approach(np.array([-1.0, 1.0]), np.array([1.0, 1.0]))
    assert d == pytest.approx(1.0) and t == pytest.approx(0.5)
    d, t = closest_approach(np.array([2.0, 0.0]), np.array([3.0, 0.0]))
    assert d == pytest.approx(2.0) and t == 0.0
    d, _ = closest_approach(np.array([0.3, 0.4]), np.array([0.3, 0.4]))  # no relative motion
    assert d == pytest.approx(0.5)


def test_feasible_plan_passes_and_counts():
    s = scn(obstacles=[], agents=[dict(a, vmax=3.0) for a in scenario_dict()["agents"]])
    P = s.straight_line()
    P[0, 1:-1, 1] = 0.3   # agent 0 detours low, agent 1 high: 0.4 apart > 0.1
    P[1, 1:-1, 1] = 0.7
    P[:, 1, 0] = P[:, 0, 0]  # first and last steps are pure sideways moves of 0.2 m
    P[:, -2, 0] = P[:, -1, 0]
    r = check(s, P)
    N, H = 2, 21
    assert r.constraints == {"endpoints": 2 * N, "velocity": N * (H - 1), "agent_agent": H,
                             "agent_obstacle": 0, "workspace": N * H}
    assert r.feasible, r.details
    assert r.violation_rate == 0 and r.max_violation == 0 and r.continuous_collisions == 0
    assert r.path_length == pytest.approx(float(path_length(P)))


def test_head_on_swap_is_caught():
    s = scn(obstacles=[])
    r = check(s, s.straight_line())
    assert not r.feasible
    # waypoint 10 puts both at (0.5, 0.5); waypoints 9 and 11 are 0.08 apart (< 0.1)
    assert r.violations["agent_agent"] == 3
    assert r.max_violation == pytest.approx(0.1)
    assert r.continuous_collisions == 1
    assert r.violation_rate == pytest.approx(100 * 3 / (4 + 40 + 21 + 0 + 42))


def test_collision_only_between_waypoints():
    # Two agents cross an X; at waypoints they are far apart, mid-segment they meet.
    s = scn(horizon=2, dt=1.0, obstacles=[], agents=[
        {"start": [0.2, 0.2], "goal": [0.8, 0.8], "radius": 0.05, "vmax": 1.0},
        {"start": [0.8, 0.2], "goal": [0.2, 0.8], "radius": 0.05, "vmax": 1.0}])
    r = check(s, s.straight_line())
    assert sum(r.violations.values()) == 0
    assert r.continuous_collisions == 1 and not r.feasible
    aa, _ = continuous_penetrations(s, s.straight_line())
    assert aa[0] == pytest.approx(0.1)


def test_obstacle_corner_cut_between_waypoints():
    # The agent's waypoints clear the obstacle but the straight segment passes through it.
    s = scn(horizon=3, dt=1.0, obstacles=[{"center": [0.5, 0.5], "radius": 0.1}], agents=[
        {"start": [0.2, 0.5], "goal": [0.8, 0.5], "radius": 0.05, "vmax": 1.0}])
    P = np.array([[[0.2, 0.5], [0.5, 0.36], [0.8, 0.5]]])  # waypoint 1 is 0.14 from the centre
    r = check(s, P)
    assert r.violations["agent_obstacle"] == 1  # 0.14 < 0.15
    P[0, 1] = [0.5, 0.34]   # 0.16 from the centre: the waypoints clear it, the segments do not
    r = check(s, P)
    assert r.violations["agent_obstacle"] == 0 and r.continuous_collisions == 1 and not r.feasible
    P[0, 1] = [0.5, 0.2]    # a wide berth: segments clear too
    assert check(s, P).feasible


def test_endpoint_velocity_workspace_violations():
    s = scn(obstacles=[], agents=[dict(a, vmax=3.0) for a in scenario_dict()["agents"]])
    P = s.straight_line()
    P[1, 1:-1, 1] = 0.7
    P[0, 1:-1, 1] = 0.3
    P[:, 1, 0] = P[:, 0, 0]
    P[:, -2, 0] = P[:, -1, 0]
    P[0, 0] += [0.0, 0.01]       # start missed by 1 cm
    P[1, 5] = [0.97, 0.4]        # outside the wall (x + r = 1.02) and a long jump
    r = check(s, P)
    assert r.violations["endpoints"] == 1
    assert r.violations["workspace"] == 1
    assert r.violations["velocity"] == 2  # into and out of waypoint 5
    jump = max(np.linalg.norm(P[1, 5] - P[1, 4]), np.linalg.norm(P[1, 6] - P[1, 5])) - 0.3
    assert r.max_violation == pytest.approx(max(0.01, jump))
    assert not r.feasible
    assert any("start missed" in d for d in r.details)


def test_violation_within_tolerance_is_not_counted():
    s = scn(obstacles=[])
    P = s.straight_line()
    P[0, 1:-1, 1] = 0.5 - 0.05 + 0.5e-6  # lanes 0.1 - 0.5e-6 apart: inside the tolerance
    P[1, 1:-1, 1] = 0.5 + 0.05
    P[:, 1, 0] = P[:, 0, 0]
    P[:, -2, 0] = P[:, -1, 0]
    r = check(s, P)
    assert r.violations["agent_agent"] == 0 and r.continuous_collisions == 0


def test_active_sets_match_brute_force():
    rng = np.random.default_rng(3)
    P = rng.random((12, 9, 2))
    radii = rng.uniform(0.01, 0.04, 12)
    h, i, j = near_agent_pairs(P, radii, 0.02)
    I, J = pair_indices(12)
    rel = P[I] - P[J]
    d, _ = closest_approach(rel[:, :-1], rel[:, 1:])
    bf = {(hh, I[p], J[p]) for p, hh in zip(*np.nonzero(d < (radii[I] + radii[J])[:, None] + 0.02))}
    assert set(zip(h, i, j)) == bf and len(bf) > 0
    centers, orad = rng.random((5, 2)), rng.uniform(0.02, 0.1, 5)
    h, i, k = near_obstacle_pairs(P, radii, centers, orad, 0.01)
    rel = P[:, :, None, :] - centers
    d, _ = closest_approach(rel[:, :-1], rel[:, 1:])
    bf = {(hh, ii, kk) for ii, hh, kk in zip(*np.nonzero(d < radii[:, None, None] + orad + 0.01))}
    assert set(zip(h, i, k)) == bf and len(bf) > 0


def test_active_set_queries_agree_between_the_dense_and_the_tree_branch(monkeypatch):
    """Small problems are tested all pairs at once, large ones through a KD-tree: same pairs."""
    import pdmsim.constraints as C
    from pdmsim import active_sets

    rng = np.random.default_rng(5)
    n, H, M = 12, 30, 15
    P = rng.uniform(0, 1, (n, 1, 2)) + np.cumsum(rng.normal(0, 0.03, (n, H, 2)), axis=1)
    radii, centers, orad = rng.uniform(0.02, 0.05, n), rng.uniform(0, 1, (M, 2)), rng.uniform(0.03, 0.08, M)
    out = {}
    for name, limit in (("dense", 10**9), ("tree", 0)):
        monkeypatch.setattr(active_sets, "DENSE_PAIRS", limit)
        out[name] = (C.near_agent_pairs(P, radii, 0.05), C.near_obstacle_pairs(P, radii, centers, orad, 0.05))
    (a_d, o_d), (a_t, o_t) = out["dense"], out["tree"]
    assert len(a_d[0]) > 10 and len(o_d[0]) > 10  # the case is not empty
    for x, y in zip(a_d, a_t):
        np.testing.assert_array_equal(x, y)
    assert set(zip(*(v.tolist() for v in o_d))) == set(zip(*(v.tolist() for v in o_t)))


@pytest.mark.parametrize("seed", range(4))
def test_check_agrees_with_the_dense_definition(seed, monkeypatch):
    """``check`` evaluates separation on active sets; the dense arrays of the definition
    (every pair at every waypoint and segment) must give the same counts and worst amount,
    through both branches of the active-set queries."""
    import pdmsim.constraints as C
    from pdmsim import active_sets

    rng = np.random.default_rng(seed)
    n, H, M = 9, 12, 6
    agents = [{"start": s_.tolist(), "goal": g.tolist(), "radius": 0.03, "vmax": 2.0}
              for s_, g in zip(rng.uniform(0.1, 0.3, (n, 2)) + np.arange(n)[:, None] * [0.07, 0.0],
                               rng.uniform(0.6, 0.9, (n, 2)))]
    s = Scenario.from_dict(scenario_dict(agents=[dict(a, start=[0.1 + 0.09 * k, 0.1],
                                                      goal=[0.1 + 0.09 * k, 0.9]) for k, a in enumerate(agents)],
                                         horizon=H, obstacles=[]))
    s = Scenario(**{**s.__dict__, "obstacle_centers": rng.uniform(0.2, 0.8, (M, 2)),
                    "obstacle_radii": rng.uniform(0.02, 0.06, M)})
    P = s.straight_line() + rng.normal(0, 0.04, (n, H, 2))
    dense = C.violation_amounts(s, P)
    aa, ao = C.continuous_penetrations(s, P)
    for limit in (10**9, 0):
        monkeypatch.setattr(active_sets, "DENSE_PAIRS", limit)
        r = check(s, P)
        for kind, v in dense.items():
            assert r.violations[kind] == np.count_nonzero(v > C.TOL), kind
            assert r.constraints[kind] == v.size, kind
        assert r.continuous_collisions == np.count_nonzero(aa > C.TOL) + np.count_nonzero(ao > C.TOL)
        assert r.violations["agent_agent"] > 0 and r.violations["agent_obstacle"] > 0
        worst = max(float(v.max()) for v in dense.values() if v.size)
        assert r.max_violation == pytest.approx(max(worst, 0.0))
        assert len(r.details) == 10 and r.more > 0


NON_FINITE = (np.nan, np.inf, -np.inf)


def _three_agents():
    """Three agents in lanes, far from each other and from the cylinder: a feasible plan."""
    d = scenario_dict(obstacles=[{"center": [0.5, 0.9], "radius": 0.04}], agents=[
        {"start": [0.1, y], "goal": [0.9, y], "radius": 0.04, "vmax": 0.8} for y in (0.2, 0.45, 0.7)])
    s = Scenario.from_dict(d)
    return s, s.straight_line()


def _non_finite_cases():
    """(agent, waypoint, coordinate, value) for every kind of position: start, interior and
    goal waypoints, x and y, the first, a middle and the last agent, NaN, +inf and -inf."""
    H = 21
    for i in (0, 1, 2):
        for h in (0, 1, 10, H - 2, H - 1):
            for c in (0, 1):
                for v in NON_FINITE:
                    yield i, h, c, v


def test_the_plan_of_the_non_finite_tests_is_feasible():
    from pdmsim.constraints import worst_violation
    from planners.projection.problem import Problem, certify

    s, P = _three_agents()
    assert check(s, P).feasible
    assert worst_violation(s, P) == 0.0
    assert certify(s, np.zeros(3), P) == (True, 0.0)
    assert Problem(s, np.zeros(3)).verdict(P) == (True, 0.0)


@pytest.mark.parametrize("i,h,c,v", list(_non_finite_cases()))
def test_a_non_finite_position_is_never_feasible(i, h, c, v):
    """check refuses it (InputError naming agent and waypoint); the referee's worst violation,
    the projection's certificate and its cached verdict all say infeasible, by inf."""
    from pdmsim.constraints import worst_violation
    from pdmsim.errors import InputError
    from planners.projection.problem import Problem, certify

    s, P = _three_agents()
    P[i, h, c] = v
    with pytest.raises(InputError, match=f"agent {i}: waypoint {h}"):
        check(s, P)
    assert worst_violation(s, P) == np.inf
    assert worst_violation(s, P, margins=np.full(3, 0.003)) == np.inf
    assert certify(s, np.zeros(3), P) == (False, np.inf)
    prob = Problem(s, np.zeros(3))
    assert prob.verdict(P) == (False, np.inf)
    P[i, h, c] = s.straight_line()[i, h, c]  # the verdict is per plan, not cached across plans
    assert prob.verdict(P) == (True, 0.0)


def test_check_refuses_an_absurd_position():
    from pdmsim.constraints import worst_violation
    from pdmsim.errors import InputError

    s = scn(obstacles=[])
    P = s.straight_line()
    P[1, 3, 0] = 1e300
    with pytest.raises(InputError, match="agent 1: waypoint 3"):
        check(s, P)
    assert worst_violation(s, P) == np.inf


@pytest.mark.parametrize("seed", range(6))
def test_certificate_and_check_are_one_referee(seed):
    """certify's (feasible, worst) is check's verdict and the largest amount of the dense
    definition, continuous time included, with and without margins."""
    import pdmsim.constraints as C
    from planners.projection.problem import certify

    rng = np.random.default_rng(seed)
    n, H = 6, 15
    d = scenario_dict(horizon=H, obstacles=[{"center": [0.5, 0.5], "radius": 0.06}], agents=[
        {"start": [0.1, 0.1 + 0.15 * k], "goal": [0.9, 0.9 - 0.15 * k], "radius": 0.03, "vmax": 1.5}
        for k in range(n)])
    s = Scenario.from_dict(d)
    for noise in (0.0, 0.002, 0.03):
        P = s.straight_line() + rng.normal(0, noise, (n, H, 2))
        for m in (np.zeros(n), np.full(n, 0.01), rng.uniform(0, 0.02, (n, H))):
            dense = C.violation_amounts(s, P, margins=m)
            aa, ao = C.continuous_penetrations(s, P, margins=m)
            expect = max(max(float(v.max()) for v in [*dense.values(), aa, ao] if v.size), 0.0)
            ok, worst = certify(s, m, P)
            assert worst == expect
            assert ok == check(s, P, margins=m).feasible == (expect <= C.TOL)


# ------------------------------------------------------------------ the acceleration family


def _accel_scenario(amax=(2.0, None), H=21):
    d = scenario_dict(obstacles=[], horizon=H)
    d["agents"][0]["start"], d["agents"][0]["goal"] = [0.1, 0.3], [0.9, 0.3]
    d["agents"][1]["start"], d["agents"][1]["goal"] = [0.9, 0.7], [0.1, 0.7]
    for a, v in zip(d["agents"], amax):
        if v is not None:
            a["amax"] = v
    return Scenario.from_dict(d)


def _smooth_line(s):
    """(N, H, 2) rest-to-rest straight lines with a cosine speed profile: smooth, within limits."""
    u = 0.5 - 0.5 * np.cos(np.pi * np.linspace(0, 1, s.horizon))
    return s.starts[:, None] * (1 - u[None, :, None]) + s.goals[:, None] * u[None, :, None]


def test_acceleration_family_counts_agents_with_amax_only():
    s = _accel_scenario()
    P = _smooth_line(s)
    r = check(s, P)
    assert r.feasible, r.details
    assert r.constraints["acceleration"] == 1 * s.horizon   # N_a * H: agent 0 only
    assert r.violations["acceleration"] == 0
    old = check(_accel_scenario(amax=(None, None)), P)
    assert "acceleration" not in old.constraints and "acceleration" not in old.violations


def test_a_planted_acceleration_violation_is_counted_alone():
    s = _accel_scenario(amax=(2.0, 2.0))
    P = _smooth_line(s)
    lim = s.accel_limits[0]
    # move waypoint 10 of agent 1 sideways: its second difference at h = 10 grows by twice the shift (1.4 amax dt^2),
    # at h = 9 and 11 by the shift (0.7 of it, within); speeds and clearances stay fine
    P[1, 10, 1] += 0.7 * lim
    r = check(s, P)
    assert r.violations == {"endpoints": 0, "velocity": 0, "agent_agent": 0, "agent_obstacle": 0,
                            "workspace": 0, "acceleration": 1}
    assert not r.feasible and r.continuous_collisions == 0
    assert any("agent 1: waypoint 10" in line for line in r.details)


def test_acceleration_at_the_ends_means_at_rest():
    s = _accel_scenario(amax=(2.0, 2.0))
    # constant speed from the first waypoint on: it starts (and stops) from rest at once
    r = check(s, s.straight_line())
    assert r.violations["acceleration"] == 4   # h = 0 and h = H-1 of each agent
    assert r.violations["velocity"] == 0
