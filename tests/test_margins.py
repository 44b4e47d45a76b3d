import numpy as np
import pytest

from controllers.tracker import tracking_error_bound
from pdmsim.constraints import check
from pdmsim.errors import InputError
from pdmsim.margins import (endpoint_capped, endpoint_clearances, inflated, plan_margins, resolve_margins,
                            rest_reach, rest_spans, tracking_margins)
from pdmsim.scenario import Scenario
from conftest import scenario_dict

UNIT = np.array([[0.0, 0.0], [1.0, 1.0]])
M = 0.0026  # the full margin of the tests below [m]


def cylinder_start(amax=None, horizon=12, extra_obstacle=None) -> Scenario:
    """One disc (r 0.05, vmax 0.5, dt 0.1) whose start is 1 mm from a cylinder at (0.5, 0.5),
    r 0.1, heading right to (0.9, 0.5), far from everything."""
    oc, orad = [[0.5, 0.5]], [0.1]
    if extra_obstacle is not None:
        oc, orad = oc + [extra_obstacle[0]], orad + [extra_obstacle[1]]
    return Scenario("capped", "test", UNIT, horizon, 0.1, np.array([[0.651, 0.5]]), np.array([[0.9, 0.5]]),
                    np.array([0.05]), np.array([0.5]), np.array(oc), np.array(orad),
                    amax=None if amax is None else np.array([amax])).validate()


def test_default_margin_is_the_trackers_bound_per_agent():
    d = scenario_dict()
    d["agents"][1]["vmax"] = 0.4
    s = Scenario.from_dict(d)
    expected = tracking_error_bound(np.array([0.8, 0.4]), 0.1)
    np.testing.assert_allclose(tracking_margins(s), expected)
    # endpoints far from everything: the full margin at every waypoint
    np.testing.assert_array_equal(resolve_margins(s), np.repeat(expected[:, None], s.horizon, axis=1))
    np.testing.assert_allclose(inflated(s, 0.01).radii, s.radii + 0.01)
    np.testing.assert_allclose(inflated(s, 0.01).obstacle_radii, s.obstacle_radii)


def test_cap_near_the_endpoint_only_and_bad_values():
    d = scenario_dict()
    d["agents"][0]["start"] = [0.052, 0.5]     # 2 mm from the left wall
    s = Scenario.from_dict(d)
    m = resolve_margins(s, 0.005)
    assert m.shape == (2, s.horizon)
    np.testing.assert_allclose(m[:, 0], [0.002, 0.005])
    np.testing.assert_allclose(m[:, 1:], 0.005)  # one step at vmax 0.8 (8 cm) restores it
    np.testing.assert_allclose(endpoint_capped(s, np.full(2, 0.005)), [0.002, 0.005])
    np.testing.assert_array_equal(resolve_margins(s, m), m)  # idempotent
    for bad in (-0.1, float("nan"), [0.1, 0.1, 0.1], np.zeros((2, 3))):
        with pytest.raises(InputError, match="margin"):
            resolve_margins(s, bad)


def test_ramp_from_a_start_one_millimetre_from_a_cylinder():
    # amax 0.2 m/s^2, dt 0.1: from rest the agent covers 2 mm, then 6 mm, ...; the margin is
    # the cap at the start, start clearance + half that distance while it is below M, then M.
    scn = cylinder_start(amax=0.2, horizon=30)
    np.testing.assert_allclose(endpoint_clearances(scn)[0], [0.001, 0.05])
    np.testing.assert_allclose(rest_reach(scn, np.arange(4))[0], [0.0, 0.002, 0.006, 0.012])
    m = resolve_margins(scn, M)[0]
    np.testing.assert_allclose(m[0], 0.001)
    np.testing.assert_allclose(m[1], 0.001 + 0.002 / 2)
    np.testing.assert_allclose(m[2:], M)
    # without amax one step at vmax (5 cm) restores the full margin
    m = resolve_margins(cylinder_start(), M)[0]
    np.testing.assert_allclose(m, [0.001] + [M] * 11)


def test_a_capped_agent_must_leave_its_start():
    scn = cylinder_start()
    margins = resolve_margins(scn, M)
    s, g = scn.starts[0], scn.goals[0]
    leave = scn.straight_line()
    wait = leave.copy()
    wait[0, :4] = s  # rests at the capped start for three steps, then goes
    wait[0, 3:] = s + np.linspace(0.0, 1.0, 9)[:, None] * (g - s)
    assert check(scn, wait).feasible and check(scn, leave).feasible
    assert check(scn, leave, margins=margins).feasible
    rep = check(scn, wait, margins=margins)
    assert not rep.feasible
    assert rep.violations["agent_obstacle"] == 3  # waypoints 1, 2 and 3, at the start
    # the same margins as the old per-agent cap (the smallest over the path) let it wait
    assert check(scn, wait, margins=endpoint_capped(scn, np.full(1, M))).feasible


def test_rest_aware_margins_let_a_capped_agent_wait_at_its_start_and_nowhere_else():
    scn = cylinder_start(horizon=30)
    leave = scn.straight_line()
    wait = leave.copy()
    wait[0, :6] = scn.starts[0]  # rests at the capped start until waypoint 5, then goes
    wait[0, 5:] = scn.starts[0] + np.linspace(0.0, 1.0, 25)[:, None] * (scn.goals[0] - scn.starts[0])
    hover = wait.copy()
    hover[0, 1:5] += [0.0005, 0.0]  # 0.5 mm off the start, away from the cylinder: moving, not at rest
    np.testing.assert_array_equal(rest_spans(scn, wait), [[5, 29]])
    np.testing.assert_array_equal(rest_spans(scn, leave), [[0, 29]])
    static = resolve_margins(scn, M)
    m = plan_margins(scn, wait, M)
    np.testing.assert_allclose(m[0, :6], 0.001)  # the cap while at rest
    np.testing.assert_allclose(m[0, 6:], M)  # one step at vmax from where it leaves restores it
    # with amax the ramp starts at the waypoint it leaves: 2 mm covered one step later
    slow = cylinder_start(amax=0.2, horizon=30)
    np.testing.assert_allclose(plan_margins(slow, wait, M)[0, 5:8], [0.001, 0.001 + 0.002 / 2, M])
    np.testing.assert_array_equal(plan_margins(scn, leave, M), static)  # no rest: the same margins
    assert np.all(m <= static)
    assert not check(scn, wait, margins=static).feasible
    assert check(scn, wait, margins=m).feasible
    rep = check(scn, hover, margins=plan_margins(scn, hover, M))
    # waypoints 1-4 (1.5 mm clear) and 5, back at the start after moving: the full margin at each
    assert not rep.feasible and rep.violations["agent_obstacle"] == 5
    # the same at a goal 1 mm from the cylinder
    back = Scenario("capped-goal", "test", UNIT, 30, 0.1, scn.goals, scn.starts, scn.radii, scn.vmax,
                    scn.obstacle_centers, scn.obstacle_radii, amax=scn.amax).validate()
    arrive = wait[:, ::-1].copy()  # arrives at waypoint 24 and rests there
    np.testing.assert_array_equal(rest_spans(back, arrive), [[0, 24]])
    assert not check(back, arrive, margins=resolve_margins(back, M)).feasible
    assert check(back, arrive, margins=plan_margins(back, arrive, M)).feasible


def test_capped_starts_of_two_agents_must_part():
    # Two discs whose starts are 1 mm apart: half the gap each at t = 0, the full margin after.
    scn = Scenario("pair", "test", UNIT, 12, 0.1, np.array([[0.3, 0.5], [0.401, 0.5]]),
                   np.array([[0.3, 0.2], [0.401, 0.8]]), np.full(2, 0.05), np.full(2, 0.5)).validate()
    margins = resolve_margins(scn, M)
    np.testing.assert_allclose(margins[:, 0], 0.0005)
    np.testing.assert_allclose(margins[:, 1:], M)
    part = scn.straight_line()
    wait = part.copy()
    wait[:, :3] = scn.starts[:, None]
    wait[:, 2:] = scn.starts[:, None] + np.linspace(0.0, 1.0, 10)[None, :, None] * (scn.goals - scn.starts)[:, None]
    assert check(scn, part, margins=margins).feasible
    assert not check(scn, wait, margins=margins).feasible
    assert check(scn, wait).feasible
    # both at rest at their starts: no tracking error, so the rest-aware verdict lets them wait
    assert check(scn, wait, margins=plan_margins(scn, wait)).feasible


def test_a_capped_agent_keeps_the_full_margin_mid_path():
    # The old bug: the start's cap applied to the whole path. Passing a second cylinder 2 mm
    # away mid-path (beyond the 1 mm cap, inside the 2.6 mm margin) must fail with margins.
    scn = cylinder_start(extra_obstacle=([0.78, 0.5 + 0.05 + 0.05 + 0.002], 0.05))
    P = scn.straight_line()
    d = np.linalg.norm(P[0] - scn.obstacle_centers[1], axis=-1).min() - 0.1
    assert 0.001 < d < M
    assert check(scn, P).feasible
    assert check(scn, P, margins=endpoint_capped(scn, np.full(1, M))).feasible  # the old verdict
    rep = check(scn, P, margins=resolve_margins(scn, M))
    assert not rep.feasible and rep.violations["agent_obstacle"] >= 1


def test_per_agent_margins_match_inflated_radii_exactly():
    from pdmsim.generators import generate

    scn = generate("obstacle-dense", seed=5, n_agents=6)
    P = scn.straight_line() + np.random.default_rng(0).normal(0, 0.03, (6, scn.horizon, 2))
    m = np.linspace(0.001, 0.004, 6)
    a = check(inflated(scn, m), P).to_json()
    assert check(scn, P, margins=m).to_json() == a
    assert check(scn, P, margins=np.repeat(m[:, None], scn.horizon, axis=1)).to_json() == a
    with pytest.raises(InputError, match="margins"):
        check(scn, P, margins=np.zeros((6, 3)))


def test_capped_agents_plans_execute_without_contact():
    # Agent 0 starts 1 mm from a cylinder and 1 mm from agent 1's start (the tracker's margin
    # is 1.1 mm): the projection of the straight line (the default method) and the prioritized
    # planner keep the margins per waypoint, and the robots execute both plans in MuJoCo
    # without contact, reaching their goals.
    from pdmsim.execute import simulate
    from planners.classical.prioritized import plan_prioritized
    from planners.projection import project

    scn = Scenario("capped-exec", "test", UNIT, 30, 0.1, np.array([[0.379, 0.5], [0.379, 0.419]]),
                   np.array([[0.75, 0.55], [0.8, 0.2]]), np.full(2, 0.04), np.full(2, 0.5),
                   np.array([[0.5, 0.5]]), np.array([0.08])).validate()
    margins = resolve_margins(scn)
    full = tracking_margins(scn)
    np.testing.assert_allclose(margins[:, 0], 0.0005)  # half the 1 mm gap between the starts
    assert np.all(margins[:, 0] < full) and np.all(margins[:, 1:] == full[:, None])
    res = project(scn, scn.straight_line())
    assert res.feasible and res.certificate.margin_applied == pytest.approx(0.0005)
    assert not check(scn, scn.straight_line()).feasible  # the line runs through the cylinder
    pp = plan_prioritized(scn, seed=0, time_limit=30)
    assert pp.solved, pp.stats
    for plan in (res.positions, pp.trajectories):
        assert check(scn, plan, margins=margins).feasible
        ex = simulate(scn, plan)
        assert ex.contacts == 0 and ex.goals_reached == 2 and ex.ok, ex.causes
    # Both robots rest at their capped starts for 6 steps, then run pp's plan: the rest-aware
    # verdict passes it (the plan-independent margins do not), and it executes without contact.
    import dataclasses

    late = dataclasses.replace(scn, horizon=36)
    plan = np.concatenate([np.repeat(scn.starts[:, None], 6, axis=1), pp.trajectories], axis=1)
    assert not check(late, plan, margins=resolve_margins(late)).feasible
    assert check(late, plan, margins=plan_margins(late, plan)).feasible
    ex = simulate(late, plan)
    assert ex.contacts == 0 and ex.goals_reached == 2 and ex.ok, ex.causes


@pytest.mark.parametrize("kind", ["obstacle", "agent"])
def test_a_margin_peaking_at_one_waypoint_is_checked_there(kind):
    # Margins 0, 1 cm, 0 at the three waypoints: only waypoint 1 asks for the centimetre, and
    # the segments on both sides keep the smaller (zero) margin, so the active sets must test
    # each segment at the larger radius of its ends to see it.
    agents = 1 if kind == "obstacle" else 2
    starts = np.array([[0.2, 0.5], [0.2, 0.605]])[:agents]
    goals = np.array([[0.3, 0.5], [0.3, 0.605]])[:agents]
    oc, orad = (np.array([[0.25, 0.605]]), np.array([0.05])) if kind == "obstacle" else (np.zeros((0, 2)), np.zeros(0))
    scn = Scenario("peak", "test", UNIT, 3, 0.1, starts, goals, np.full(agents, 0.05), np.full(agents, 1.0),
                   oc, orad).validate()
    P = scn.straight_line()  # 5 mm apart all the way
    peak = np.zeros((agents, 3))
    peak[0, 1] = 0.01
    assert check(scn, P).feasible
    assert check(scn, P, margins=np.zeros((agents, 3))).feasible
    rep = check(scn, P, margins=peak)
    key = "agent_obstacle" if kind == "obstacle" else "agent_agent"
    assert not rep.feasible and rep.violations[key] == 1 and rep.continuous_collisions == 0, rep.details
    assert "waypoint 1" in rep.details[0]
