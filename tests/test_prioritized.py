"""The prioritized planner: every returned plan is feasible with the margin, waiting, failures."""
from __future__ import annotations

import time

import numpy as np
import pytest

from pdmsim.generators import generate
from pdmsim.constraints import check, closest_approach
from pdmsim.errors import InputError
from pdmsim.scenario import Scenario
from pdmsim.margins import inflated, resolve_margins
from planners.classical.prioritized import plan_prioritized
from planners.classical.roadmap import build_roadmap
from planners.classical.spacetime import segment_clear

UNIT = np.array([[0.0, 0.0], [1.0, 1.0]])


def scenario(starts, goals, radii, vmax, oc=(), orad=(), H=64, dt=0.1, name="t") -> Scenario:
    starts = np.asarray(starts, float)
    n = len(starts)
    return Scenario(name, "test", UNIT.copy(), H, dt, starts, np.asarray(goals, float),
                    np.broadcast_to(np.asarray(radii, float), (n,)).copy(),
                    np.broadcast_to(np.asarray(vmax, float), (n,)).copy(),
                    np.asarray(oc, float).reshape(-1, 2), np.asarray(orad, float).reshape(-1)).validate()


def gap_swap(H=64) -> Scenario:
    """Two agents swap through a gap in a wall that lets one disc through at a time."""
    R, gap = 0.25, 0.09  # a 0.09 m gap: one disc of 0.03 m fits (0.06 + margins), two do not
    oc = [[0.5, 0.5 + gap / 2 + R], [0.5, 0.5 - gap / 2 - R]]
    return scenario([[0.3, 0.5], [0.7, 0.5]], [[0.7, 0.5], [0.3, 0.5]], 0.03, 0.5, oc, [R, R], H=H)


def random_scenario(seed: int, n: int, m: int) -> Scenario:
    """Random discs of two sizes among random cylinders, rejection-sampled apart."""
    rng = np.random.default_rng(seed)
    radii = rng.choice([0.02, 0.03], n)
    oc = rng.uniform(0.15, 0.85, (m, 2))
    orad = rng.uniform(0.03, 0.06, m)

    def place():
        pts = []
        while len(pts) < n:
            r = radii[len(pts)]
            p = rng.uniform(r + 0.01, 1 - r - 0.01, 2)
            if m and np.any(np.linalg.norm(oc - p, axis=1) < orad + r + 0.01):
                continue
            if any(np.linalg.norm(q - p) < r + radii[j] + 0.01 for j, q in enumerate(pts)):
                continue
            pts.append(p)
        return np.array(pts)

    return scenario(place(), place(), radii, rng.choice([0.4, 0.5], n), oc, orad, name=f"r{seed}")


def assert_feasible_with_margin(scn, res, margin):
    assert res.solved and res.trajectories.shape == (scn.n_agents, scn.horizon, 2)
    assert check(scn, res.trajectories).feasible
    assert check(scn, res.trajectories, margins=margin).feasible


@pytest.mark.parametrize("seed", range(4))
def test_random_plans_pass_check_with_margin(seed):
    scn = random_scenario(seed, n=6, m=6)
    res = plan_prioritized(scn, seed=seed, time_limit=20, margin=0.004)
    assert_feasible_with_margin(scn, res, 0.004)
    # Endpoints are exact and the goal is held to the end.
    np.testing.assert_array_equal(res.trajectories[:, 0], scn.starts)
    np.testing.assert_array_equal(res.trajectories[:, -1], scn.goals)


@pytest.mark.parametrize("family", ["obstacle-dense", "narrow-corridor", "circle-swap"])
def test_generated_families_pass_check(family):
    scn = generate(family, seed=3)
    res = plan_prioritized(scn, seed=3, time_limit=20)  # the tracker's margin
    assert res.solved, res.stats

    assert_feasible_with_margin(scn, res, resolve_margins(scn))


def test_gap_swap_needs_waiting_and_is_solved():
    scn = gap_swap()
    # Straight lines would meet head-on in the gap: the instance is not trivial.
    assert not check(scn, scn.straight_line()).feasible
    res = plan_prioritized(scn, seed=0, time_limit=20, margin=0.002)
    assert_feasible_with_margin(scn, res, 0.002)
    # Some agent stands still for a while before it sets off: it lets the other one pass.
    steps = np.linalg.norm(np.diff(res.trajectories, axis=1), axis=-1)  # (N, H-1)
    last_move = [np.flatnonzero(s > 0).max() for s in steps]
    waits = [np.count_nonzero(s[:lm] == 0) for s, lm in zip(steps, last_move)]
    assert max(waits) >= 2


def test_horizon_too_short_for_the_swap_fails_quickly():
    # Each agent alone could cross in 12 waypoints, but not one after the other.
    scn = gap_swap(H=12)
    t0 = time.perf_counter()
    res = plan_prioritized(scn, seed=0, time_limit=5.0, margin=0.002)
    assert not res.solved and res.trajectories is None
    assert time.perf_counter() - t0 < 5.0 + 1.0
    assert "priority orders failed" in res.stats["reason"]


def test_walled_in_goal_is_reported_failed_within_the_time_limit():
    ring = 0.12
    ang = np.linspace(0, 2 * np.pi, 14, endpoint=False)
    oc = np.array([0.7, 0.7]) + ring * np.c_[np.cos(ang), np.sin(ang)]  # overlapping discs: closed
    scn = scenario([[0.2, 0.2], [0.2, 0.8]], [[0.7, 0.7], [0.8, 0.2]], 0.02, 0.5, oc,
                   np.full(14, 0.04))
    t0 = time.perf_counter()
    res = plan_prioritized(scn, seed=0, time_limit=2.0, margin=0.002)
    assert time.perf_counter() - t0 < 2.0 + 1.0
    assert not res.solved and res.trajectories is None
    assert "agent 0" in res.stats["reason"]


def test_time_limit_is_respected_on_a_hard_instance():
    # Many agents, a tiny time budget: it must give up on time and say so.
    scn = random_scenario(7, n=12, m=6)
    t0 = time.perf_counter()
    res = plan_prioritized(scn, seed=0, time_limit=0.05, margin=0.004)
    assert time.perf_counter() - t0 < 0.05 + 1.5  # roadmap construction is not interruptible
    if not res.solved:
        assert "time limit" in res.stats["reason"]
    else:
        assert_feasible_with_margin(scn, res, 0.004)


def test_same_seed_same_plan():
    scn = random_scenario(1, n=6, m=6)
    a = plan_prioritized(scn, seed=5, margin=0.003)
    b = plan_prioritized(scn, seed=5, margin=0.003)
    assert a.solved and b.solved
    np.testing.assert_array_equal(a.trajectories, b.trajectories)


def test_margin_is_capped_where_a_start_cannot_keep_it():
    # Starts 0.001 m apart (surface to surface): feasible as given, not with a 0.003 m margin.
    # Endpoints are fixed (the robot rests there), so that agent's margin shrinks to fit.
    scn = scenario([[0.3, 0.5], [0.341, 0.5]], [[0.7, 0.3], [0.7, 0.7]], 0.02, 0.5)
    res = plan_prioritized(scn, seed=0, margin=0.003)
    capped = resolve_margins(scn, 0.003)
    np.testing.assert_allclose(capped[:, 0], [0.0005, 0.0005])  # the cap holds at the starts
    np.testing.assert_allclose(capped[:, -1], [0.003, 0.003])   # and not at the goals
    assert res.solved
    assert_feasible_with_margin(scn, res, capped)


def test_a_roadmap_plan_short_of_the_full_margin_is_fitted_by_the_projection():
    # Starts 1 mm apart, the agents swap sides: the roadmaps keep only the start's cap (each
    # agent's smallest margin), so the assembled plan comes closer than the full margin away
    # from the starts; the projection fits it, and the verdict is the per-waypoint check.
    scn = scenario([[0.3, 0.5], [0.401, 0.5]], [[0.7, 0.5], [0.2, 0.5]], 0.05, 0.5, H=30)
    margins = resolve_margins(scn, 0.0026)
    assert np.all(margins[:, 0] == pytest.approx(0.0005)) and np.all(margins[:, 1:] == 0.0026)
    res = plan_prioritized(scn, seed=0, margin=0.0026)
    assert res.solved and "margin_fit" in res.stats, res.stats
    assert_feasible_with_margin(scn, res, margins)
    assert not check(scn, res.trajectories, margins=0.0026).feasible  # the cap at the starts was needed


def test_starts_at_exactly_their_capped_clearance_are_planned():
    # Agent 0 starts 1 mm from a cylinder, agent 1 1 mm from the left wall (margin 2.6 mm):
    # the roadmaps keep r + 1 mm for them, so each start lies exactly at its roadmap's
    # clearance and must still have edges.
    scn = scenario([[0.651, 0.5], [0.051, 0.2]], [[0.9, 0.3], [0.4, 0.2]], 0.05, 0.5,
                   oc=[[0.5, 0.5]], orad=[0.1], H=30)
    margins = resolve_margins(scn, 0.0026)
    np.testing.assert_allclose(margins[:, 0], [0.001, 0.001])
    res = plan_prioritized(scn, seed=0, margin=0.0026)
    assert res.solved, res.stats
    assert_feasible_with_margin(scn, res, margins)


def test_bad_margin_is_input_error():
    with pytest.raises(InputError, match="margin"):
        plan_prioritized(gap_swap(), margin=-0.1)


def test_segment_clear_matches_dense_sampling():
    rng = np.random.default_rng(0)
    p0, p1, q0, q1 = (rng.uniform(0, 1, (500, 2)) for _ in range(4))
    sep = rng.uniform(0.05, 0.6, 500)
    s = np.linspace(0, 1, 2001)[:, None, None]
    rel = (p0 - q0) * (1 - s) + (p1 - q1) * s
    dense = np.linalg.norm(rel, axis=-1).min(axis=0)
    got = segment_clear(p0, p1, q0, q1, sep)
    exact, _ = closest_approach(p0 - q0, p1 - q1)
    assert np.all(exact <= dense + 1e-12)
    # Away from the boundary the answer must agree with the sampled one.
    clear_cut = np.abs(dense - sep) > 1e-3
    np.testing.assert_array_equal(got[clear_cut], (dense >= sep)[clear_cut])


def test_roadmap_edges_are_short_and_free():
    scn = random_scenario(2, n=2, m=8)
    c, step = 0.025, 0.05
    rm = build_roadmap(scn.workspace, scn.obstacle_centers, scn.obstacle_radii, c, step,
                       np.concatenate([scn.starts, scn.goals]), rng=np.random.default_rng(0))
    np.testing.assert_allclose(rm.xy[rm.special], np.concatenate([scn.starts, scn.goals]))
    src = np.repeat(np.arange(rm.n_vertices), np.diff(rm.indptr))
    a, b = rm.xy[src], rm.xy[rm.indices]
    assert np.all(np.linalg.norm(b - a, axis=1) <= step)
    d, _ = closest_approach(a[:, None] - scn.obstacle_centers, b[:, None] - scn.obstacle_centers)
    assert np.all(d >= c + scn.obstacle_radii - 1e-9)
    assert np.all((rm.xy >= c - 1e-9) & (rm.xy <= 1 - c + 1e-9))


def _path_cost(rm, path, goal, wait_cost):
    """Length plus wait_cost per wait up to the final arrival at ``goal`` (the searches' cost)."""
    steps = np.linalg.norm(np.diff(rm.xy[path], axis=0), axis=1)
    away = np.flatnonzero(path != goal)
    arrive = away[-1] + 1 if len(away) else 0
    return float(steps.sum() + wait_cost * np.sum(np.diff(path)[:arrive] == 0))


@pytest.mark.parametrize("make", [gap_swap, lambda: random_scenario(5, n=6, m=8)])
def test_layered_search_matches_astar_and_keeps_clear(make, monkeypatch):
    # Agents planned in turn around the earlier ones: the layered search finds a path exactly
    # as cheap as A*'s (or none where A* finds none), clear of every fixed agent at all times,
    # and ``search`` hands over to it once A*'s budget is spent.
    from planners.classical import spacetime as st

    scn = make()
    m = np.full(scn.n_agents, 0.002)
    clear, step = inflated(scn, m).radii, scn.step_limits
    traj, done, found = np.zeros((scn.n_agents, scn.horizon, 2)), [], 0
    for i in range(scn.n_agents):
        rm = build_roadmap(scn.workspace, scn.obstacle_centers, scn.obstacle_radii, clear[i], step[i],
                           np.stack([scn.starts[i], scn.goals[i]]), rng=np.random.default_rng(i))
        s, g = rm.special
        fixed = st.Obstacles.build(traj[done], clear[i] + clear[done], float(step[i]))
        args = (rm, int(s), int(g), scn.horizon, fixed, *rm.distance_fields(int(g)))
        kw = dict(wait_cost=0.1 * rm.spacing, deadline=time.perf_counter() + 30)
        a, layered = st.astar(*args, **kw), st.search_layers(*args, **kw)
        assert (a.vertices is None) == (layered.vertices is None), (a.reason, layered.reason)
        if a.vertices is None:
            continue
        found += 1
        p = layered.vertices
        assert p[0] == s and np.all(p[np.flatnonzero(p == g)[0]:] == g)
        assert _path_cost(rm, p, g, kw["wait_cost"]) == pytest.approx(_path_cost(rm, a.vertices, g, kw["wait_cost"]), abs=1e-9)
        xy = rm.xy[p]
        assert np.all(np.linalg.norm(np.diff(xy, axis=0), axis=1) <= step[i] + 1e-12)
        for j in done:
            assert segment_clear(xy[:-1], xy[1:], traj[j, :-1], traj[j, 1:], clear[i] + clear[j]).all()
        traj[i] = xy
        done.append(i)
    assert found >= 2
    calls = []
    layers = st.search_layers
    monkeypatch.setattr(st, "search_layers", lambda *a, **k: calls.append(1) or layers(*a, **k))
    monkeypatch.setattr(st, "ASTAR_SHARE", 0.0)
    monkeypatch.setattr(st, "ASTAR_MIN", 0)  # no A* budget: every search is handed over
    res = plan_prioritized(scn, seed=0, margin=0.002, time_limit=20)
    assert_feasible_with_margin(scn, res, 0.002)
    assert len(calls) >= scn.n_agents


# ------------------------------------------------------------------ acceleration limits


@pytest.mark.parametrize("family,n,m,seed", [("obstacle-dense", 4, 20, 0), ("narrow-corridor", 2, None, 1),
                                             ("circle-swap", 8, 0, 2)])
def test_plans_respect_amax(family, n, m, seed):
    import dataclasses

    from pdmsim.generators import generate
    scn = generate(family, seed, n_agents=n, n_obstacles=m)   # amax = 4 vmax, the default
    assert scn.has_amax.all()
    base = dataclasses.replace(scn, amax=None)                # the same without amax
    res = plan_prioritized(scn, seed=seed, time_limit=30)
    assert res.solved, res.stats
    rep = check(scn, res.trajectories, margins=resolve_margins(scn))
    assert rep.feasible and rep.violations["acceleration"] == 0, rep.details
    assert "amax_fit" in res.stats
    # the roadmap's own plan (no amax) breaks it: the fit did the work
    raw = plan_prioritized(base, seed=seed, time_limit=30)
    assert check(scn, raw.trajectories).violations["acceleration"] > 0
