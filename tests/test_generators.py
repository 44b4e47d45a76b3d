"""Scenario generators, the single-agent solvability check and the shipped instances."""
from __future__ import annotations

import importlib.util
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from pdmsim.constraints import check
from pdmsim.errors import InputError
from pdmsim.generators import FAMILIES, corridor_obstacles, corridor_width, generate, tracking_margin
from pdmsim.margins import tracking_margins
from pdmsim.scenario import Scenario, load_scenario
from pdmsim.solvability import (free_path, polyline_length, segments_free, single_agent_path,
                                single_agent_solvable)

ROOT = Path(__file__).resolve().parents[1]
UNIT = np.array([[0.0, 0.0], [1.0, 1.0]])


def _assert_valid_and_solvable(scn: Scenario, family: str) -> None:
    again = Scenario.from_dict(scn.to_dict())  # the loader's validation accepts it
    assert again.to_dict() == scn.to_dict()
    assert scn.family == family
    lo, hi = scn.workspace
    # cylinders lie inside the arena (the MuJoCo world puts walls on its border)
    assert np.all(scn.obstacle_centers - scn.obstacle_radii[:, None] >= lo - 1e-9)
    assert np.all(scn.obstacle_centers + scn.obstacle_radii[:, None] <= hi + 1e-9)
    budget = (scn.horizon - 1) * scn.vmax * scn.dt
    assert np.all(1.5 * np.linalg.norm(scn.goals - scn.starts, axis=1) <= budget + 1e-9)
    # alone, every agent reaches its goal keeping the planners' margin (the tracker's bound)
    margins = tracking_margins(scn)
    np.testing.assert_allclose(tracking_margin(scn.vmax), margins)  # what the generator kept
    for i in range(scn.n_agents):
        assert single_agent_solvable(scn, i, margin=margins[i]), \
            f"{scn.name}: agent {i} alone cannot reach its goal at radius + {margins[i]:.4f} m"


@settings(max_examples=25, deadline=None, derandomize=True)
@given(family=st.sampled_from(FAMILIES), seed=st.integers(0, 10_000))
def test_generated_instances_are_valid_and_solvable(family, seed):
    _assert_valid_and_solvable(generate(family, seed), family)


@pytest.mark.parametrize("family,n,m", [
    ("narrow-corridor", 6, None), ("obstacle-dense", 8, 30), ("agent-dense", 64, None),
    ("agent-dense", 40, 2), ("circle-swap", 24, 4), ("obstacle-dense", 1, 0),
])
def test_counts_are_honoured(family, n, m):
    scn = generate(family, seed=7, n_agents=n, n_obstacles=m)
    assert scn.n_agents == n
    if m is not None:
        assert scn.n_obstacles == m
    _assert_valid_and_solvable(scn, family)


def test_defaults_and_names():
    nc, od, ad, cs = (generate(f, seed=3) for f in FAMILIES[:4])
    assert (nc.n_agents, od.n_agents, od.n_obstacles, ad.n_agents, ad.n_obstacles) == (2, 4, 20, 16, 4)
    assert (cs.n_agents, cs.n_obstacles) == (8, 0)
    assert [s.name for s in (nc, od, ad, cs)] == ["nc-0003", "od-0003", "ad-0003", "cs-0003"]
    assert generate("circle-swap", seed=3, name="mine").name == "mine"
    for s in (nc, od, ad, cs):
        assert (s.horizon, s.dt) == (64, 0.1)
        np.testing.assert_array_equal(s.workspace, UNIT)


def test_agent_dense_keeps_density_constant():
    big = generate("agent-dense", seed=0, n_agents=64)
    np.testing.assert_allclose(big.workspace[1] - big.workspace[0], [2.0, 2.0])
    assert big.n_obstacles == 0  # none by default above 32 agents
    assert np.ptp(big.radii) > 0  # heterogeneous radii
    assert np.all((big.radii >= 0.02) & (big.radii <= 0.03))


def test_circle_swap_goes_to_antipodes():
    scn = generate("circle-swap", seed=5, n_agents=12)
    mid = scn.workspace.mean(axis=0)
    np.testing.assert_allclose(scn.starts + scn.goals, 2 * mid[None].repeat(12, 0), atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(scn.starts - mid, axis=1), 0.4)


def test_same_seed_same_instance_different_seed_different():
    for family in FAMILIES:
        assert generate(family, seed=11).to_dict() == generate(family, seed=11).to_dict()
        a, b = generate(family, seed=11).to_dict(), generate(family, seed=12).to_dict()
        assert a["agents"] != b["agents"]


@pytest.mark.parametrize("kwargs,field", [
    (dict(family="maze"), "family"),
    (dict(family="obstacle-dense", n_agents=0), "n_agents"),
    (dict(family="obstacle-dense", n_agents=2.5), "n_agents"),
    (dict(family="agent-dense", n_agents=True), "n_agents"),
    (dict(family="agent-dense", n_obstacles=-1), "n_obstacles"),
    (dict(family="narrow-corridor", n_agents=3), "n_agents"),
    (dict(family="narrow-corridor", n_agents=10), "n_agents"),
    (dict(family="narrow-corridor", n_obstacles=5), "n_obstacles"),
    (dict(family="circle-swap", seed=-1), "seed"),
])
def test_bad_input_names_the_field(kwargs, field):
    with pytest.raises(InputError, match=field):
        generate(**kwargs)


def test_dense_requests_still_give_solvable_instances():
    scn = generate("obstacle-dense", seed=0, n_agents=16, n_obstacles=60)
    _assert_valid_and_solvable(scn, "obstacle-dense")


def test_running_out_of_draws_raises(monkeypatch):
    import pdmsim.generators as gen
    monkeypatch.setattr(gen, "PAIR_TRIES", 0)  # no agent can ever be placed
    with pytest.raises(InputError, match="no solvable instance"):
        generate("obstacle-dense", seed=0)


# ---------------------------------------------------------------- narrow corridor


def test_narrow_corridor_straight_line_collides():
    for seed in range(4):
        scn = generate("narrow-corridor", seed=seed, n_agents=4)
        rep = check(scn, scn.straight_line())
        assert not rep.feasible
        assert rep.continuous_collisions > 0  # head-on swaps and/or the walls


def test_corridor_fits_two_discs_side_by_side_but_is_the_only_way():
    r = 0.025
    w = corridor_width(r)
    # two discs abreast, each keeping the planners' margin from the walls and from each other
    assert w >= 4 * r + 4 * tracking_margin(0.5) + 1e-3 and w <= 5 * r
    from pdmsim.generators import CORRIDOR_MARGIN, VMAX
    assert CORRIDOR_MARGIN >= tracking_margin(VMAX)
    for angle in (0.0, 0.7, math.pi / 2, 2.4):
        center = np.array([0.5, 0.5])
        u = np.array([math.cos(angle), math.sin(angle)])
        nrm = np.array([-u[1], u[0]])
        oc, orad = corridor_obstacles(UNIT, center, angle, 0.35, w)
        assert np.all(oc - orad[:, None] >= -1e-9) and np.all(oc + orad[:, None] <= 1 + 1e-9)
        # two discs abreast in the middle of the corridor touch nothing
        pair = center + np.array([-1, 1])[:, None] * (r + 0.25 * (w - 4 * r)) * nrm
        assert segments_free(pair, pair, r, UNIT, oc, orad).all()
        # one agent passes from one end to the other...
        a, b = center - 0.3 * u, center + 0.3 * u
        assert free_path(UNIT, oc, orad, r, a, b) is not None
        # ...but a disc a little wider than the corridor cannot get across at all
        big = w / 2 + 0.003
        assert segments_free(np.stack([a, b]), np.stack([a, b]), big, UNIT, oc, orad).all()
        assert free_path(UNIT, oc, orad, big, a, b) is None


# ---------------------------------------------------------------- solvability


def _scenario(starts, goals, centers, radii, vmax=0.5, r=0.025, horizon=64):
    n = len(starts)
    return Scenario(name="t", family="test", workspace=UNIT, horizon=horizon, dt=0.1,
                    starts=np.array(starts, float), goals=np.array(goals, float),
                    radii=np.full(n, r), vmax=np.full(n, vmax),
                    obstacle_centers=np.array(centers, float).reshape(-1, 2),
                    obstacle_radii=np.array(radii, float)).validate()


def _ring(center, R, rho, k):
    ang = 2 * np.pi * np.arange(k) / k
    return np.asarray(center) + R * np.stack([np.cos(ang), np.sin(ang)], axis=1), np.full(k, rho)


def test_walled_in_goal_is_unsolvable():
    # 12 cylinders of radius 0.04 on a ring of radius 0.15: gaps of ~0.0, far below 2r
    oc, orad = _ring([0.7, 0.7], 0.15, 0.04, 12)
    scn = _scenario([[0.1, 0.1]], [[0.7, 0.7]], oc, orad)
    assert not single_agent_solvable(scn, 0)
    assert single_agent_path(scn, 0) is None
    # open the ring (drop two neighbouring cylinders): solvable again
    keep = np.arange(12) > 1
    opened = _scenario([[0.1, 0.1]], [[0.7, 0.7]], oc[keep], orad[keep])
    assert single_agent_solvable(opened, 0)


def test_gap_just_narrower_than_the_disc_blocks():
    # a wall across the square with one gap; the agent's diameter is 0.05 (a gap within
    # about one grid cell, r/3, of the diameter is resolution-limited and not tested)
    def wall(gap):
        left = np.stack([np.linspace(0.02, 0.5 - gap / 2 - 0.02, 12), np.full(12, 0.5)], 1)
        right = np.stack([np.linspace(0.5 + gap / 2 + 0.02, 0.98, 12), np.full(12, 0.5)], 1)
        return np.concatenate([left, right]), np.full(24, 0.02)
    for gap, ok in ((0.046, False), (0.064, True)):
        oc, orad = wall(gap)
        scn = _scenario([[0.5, 0.15]], [[0.5, 0.85]], oc, orad)
        assert single_agent_solvable(scn, 0) is ok, gap


def test_path_is_free_short_and_within_budget():
    scn = _scenario([[0.1, 0.5]], [[0.9, 0.5]], [[0.5, 0.5]], [0.2])
    path = single_agent_path(scn, 0)
    np.testing.assert_array_equal(path[0], scn.starts[0])
    np.testing.assert_array_equal(path[-1], scn.goals[0])
    assert segments_free(path[:-1], path[1:], 0.025, UNIT, scn.obstacle_centers, scn.obstacle_radii).all()
    R, d = 0.225, 0.4  # exact shortest length around the inflated disc: two tangents and an arc
    exact = 2 * math.sqrt(d * d - R * R) + 2 * R * (math.pi / 2 - math.acos(R / d))
    assert exact <= polyline_length(path) <= 1.03 * exact
    assert single_agent_solvable(scn, 0)
    # the same geometry with a budget shorter than the detour (but longer than the line)
    tight = _scenario([[0.1, 0.5]], [[0.9, 0.5]], [[0.5, 0.5]], [0.2], vmax=0.9 / 6.3)
    assert not single_agent_solvable(tight, 0)


def test_straight_line_when_nothing_is_in_the_way():
    scn = _scenario([[0.1, 0.1]], [[0.9, 0.3]], [[0.5, 0.8]], [0.1])
    np.testing.assert_array_equal(single_agent_path(scn, 0), np.stack([scn.starts[0], scn.goals[0]]))


# ------------------------------------------------- the generators' margin: the planners'


FAR = np.array([[0.0, 0.0], [4.0, 4.0]])  # a 4 m square, where generated robots are fast


def _wall(gap, y=2.0, rho=0.03, side=4.0):
    """Cylinders (centers (M, 2), radii (M,)) of radius ``rho`` across the square at height y
    from border to border, at most one radius apart, with one opening of ``gap`` [m] between
    surfaces centred at x = side / 2."""
    k = int(math.ceil(side / 2 / rho))
    left = np.linspace(rho, side / 2 - gap / 2 - rho, k)
    xs = np.concatenate([left, side - left[::-1]])
    return np.stack([xs, np.full(len(xs), y)], axis=1), np.full(len(xs), rho)


def _budget(oc, orad, r, vmax):
    from pdmsim.generators import _Budget
    return _Budget(FAR, oc, orad, np.array([r]), np.array([vmax]))


def test_the_solvability_check_keeps_each_robots_tracker_bound():
    # At 2 m/s (a robot of a 4 m square) the tracker's bound is about 1 cm: a gap that a disc
    # inflated by 3 mm passes but one inflated by the bound does not is a wall for the planners.
    r, vmax = 0.025, 2.0
    m = tracking_margin(vmax)
    assert m > 0.009
    s, g = np.array([1.5, 1.6]), np.array([1.9, 2.4])  # the straight line meets the wall, not the gap
    narrow, wide = 2 * (r + 0.006), 2 * (r + m) + 0.03
    oc, orad = _wall(narrow)
    assert free_path(FAR, oc, orad, r + 0.003, s, g) is not None
    assert not _budget(oc, orad, r, vmax).ok(r, vmax, s, g)
    oc, orad = _wall(wide)
    assert _budget(oc, orad, r, vmax).ok(r, vmax, s, g)


def test_an_endpoint_closer_than_the_margin_is_left_through_the_ramp():
    # MARGIN (1 cm) from a cylinder is a legitimate endpoint even where the tracker's bound is
    # larger (pdmsim.margins ramps the margin there); the check accepts it when the robot can
    # step away within its first step, and refuses it in a slot it cannot leave that fast.
    from pdmsim.generators import MARGIN

    r, vmax = 0.025, 2.2
    m = tracking_margin(vmax)
    assert m > MARGIN + 0.001
    oc, orad = np.array([[2.0, 2.0]]), np.array([0.05])
    s, g = np.array([2.0 + 0.05 + r + MARGIN, 2.0]), np.array([3.0, 2.5])
    assert not segments_free(s[None], s[None], r + m, FAR, oc, orad)[0]  # the start is capped
    assert _budget(oc, orad, r, vmax).ok(r, vmax, s, g)
    assert _budget(oc, orad, r, vmax).ok(r, vmax, g, s)  # and so is a goal
    # a start in the middle of a 30 cm slot between two rows of cylinders MARGIN from it
    xs = np.arange(1.85, 2.1501, 0.015)
    rho, y = 0.03, r + MARGIN + 0.03
    oc = np.concatenate([np.stack([xs, 2.0 + y + 0 * xs], 1), np.stack([xs, 2.0 - y + 0 * xs], 1)])
    orad = np.full(len(oc), rho)
    s = np.array([2.0, 2.0])
    out = np.array([2.3, 2.0])  # along the slot and out: free at the endpoint's clearance, not at the margin
    assert segments_free(s[None], out[None], r + MARGIN - 1e-6, FAR, oc, orad)[0]
    assert not segments_free(s[None], out[None], r + m, FAR, oc, orad)[0]
    assert not _budget(oc, orad, r, vmax).ok(r, vmax, s, g)


def test_single_agent_solvable_with_the_margin_refuses_the_narrow_gap():
    r, vmax = 0.025, 2.0
    m = tracking_margin(vmax)
    oc, orad = _wall(2 * (r + 0.006))
    scn = Scenario(name="t", family="test", workspace=FAR, horizon=64, dt=0.1,
                   starts=np.array([[1.5, 1.6]]), goals=np.array([[1.9, 2.4]]), radii=np.array([r]),
                   vmax=np.array([vmax]), obstacle_centers=oc, obstacle_radii=orad,
                   amax=np.array([4 * vmax])).validate()
    np.testing.assert_allclose(tracking_margins(scn), [m])
    assert single_agent_solvable(scn, 0, margin=0.003)
    assert not single_agent_solvable(scn, 0, margin=m)


# ---------------------------------------------------------------- shipped assets


def _make_assets():
    spec = importlib.util.spec_from_file_location("make_assets", ROOT / "scripts" / "make_assets.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_shipped_assets_equal_what_the_script_generates():
    built = _make_assets().build_assets()
    assert sorted(built) == ["AS1", "AS2", "NC1", "NC2", "OD1", "OD2"]
    counts = {"NC1": 2, "NC2": 4, "OD1": 4, "OD2": 4, "AS1": 16, "AS2": 24}
    for name, scn in built.items():
        shipped = load_scenario(ROOT / "assets" / "scenarios" / f"{name}.json")
        assert shipped.name == name and shipped.n_agents == counts[name]
        assert shipped.to_dict() == scn.to_dict(), f"{name}.json is stale: run scripts/make_assets.py"


def test_segments_free_with_many_obstacles_matches_every_pair_and_keeps_its_deadline():
    # above DENSE_PAIRS the near pairs come from a KD-tree in chunks; the verdict is the
    # all-pairs one, and a passed deadline stops it
    import time

    from pdmsim.constraints import DENSE_PAIRS, closest_approach

    rng = np.random.default_rng(4)
    centers, orad = rng.uniform(0.0, 1.0, (300, 2)), rng.uniform(0.002, 0.02, 300)
    p = rng.uniform(0.05, 0.95, (2 * DENSE_PAIRS // 300 + 500, 2))
    q = p + rng.uniform(-0.03, 0.03, p.shape)
    got = segments_free(p, q, 0.01, UNIT, centers, orad)
    d, _ = closest_approach(p[:, None] - centers[None], q[:, None] - centers[None])
    inside = np.all((np.minimum(p, q) >= 0.01) & (np.maximum(p, q) <= 0.99), axis=1)
    want = inside & np.all(d >= 0.01 + orad[None] - 1e-9, axis=1)
    assert 0 < got.sum() < len(got) and np.array_equal(got, want)
    with pytest.raises(TimeoutError):
        segments_free(p, q, 0.01, UNIT, centers, orad, deadline=time.perf_counter() - 1.0)


# ------------------------------------------------------- boxes and moving cylinders


WORLD_FAMILIES = ("warehouse", "rooms", "crossing")


@pytest.mark.parametrize("family", WORLD_FAMILIES)
def test_world_families_keep_the_planners_margin(family):
    # their budget check searches free paths for the disc grown by TRACK: it must be the
    # margin the planners keep for the robots these families generate
    from pdmsim.world_families import TRACK

    scn = generate(family, seed=0)
    np.testing.assert_allclose(tracking_margins(scn), TRACK)


@pytest.mark.parametrize("family", WORLD_FAMILIES)
@pytest.mark.parametrize("seed", [0, 1, 2, 3, 4])
def test_world_families_are_valid_seeded_and_have_their_obstacles(family, seed):
    from pdmsim.geometry import box_signed_distance

    scn = generate(family, seed)
    again = Scenario.from_dict(scn.to_dict())
    assert again.to_dict() == scn.to_dict() and scn.family == family
    assert generate(family, seed).to_dict() == scn.to_dict()
    assert generate(family, seed + 100).to_dict() != scn.to_dict()
    budget = (scn.horizon - 1) * scn.vmax * scn.dt
    assert np.all(1.5 * np.linalg.norm(scn.goals - scn.starts, axis=1) <= budget + 1e-9)
    assert check(scn, scn.straight_line()).violations["agent_obstacle"] > 0   # the obstacles are in the way
    pts = np.concatenate([scn.starts, scn.goals])
    if family in ("warehouse", "rooms"):
        assert scn.n_movers == 0 and scn.n_boxes == (8 if family == "warehouse" else 6)
        assert (box_signed_distance(pts, scn.boxes).min(axis=1) >= 0.025 + 0.01 - 1e-9).all()
    if family == "rooms":
        room = lambda p: (p[:, 0] > 0.5) * 1 + (p[:, 1] > 0.5) * 2  # noqa: E731
        assert np.all(room(scn.starts) != room(scn.goals)) and scn.n_obstacles == 2
    if family == "crossing":
        assert scn.n_movers == 6 and scn.n_boxes == 0 and scn.n_obstacles == 0
        # a robot waiting at its start or goal is never touched by a mover, at any time
        t = np.linspace(0, 2 * (scn.horizon - 1) * scn.dt, 2001)
        c = scn.mover_centers(t)                                   # (T, Mm, 2)
        gap = np.linalg.norm(pts[None, :, None] - c[:, None], axis=-1) - scn.mover_radii - 0.025
        assert gap.min() > 0.01
        assert np.all((scn.starts[:, 1] > 0.5) != (scn.goals[:, 1] > 0.5))   # every agent crosses the lanes
        for p in scn.mover_paths:
            speed = np.linalg.norm(np.diff(p[:, 1:], axis=0), axis=1) / np.diff(p[:, 0])
            assert np.all((speed > 0.1) & (speed < 0.3)) and p[-1, 0] >= (scn.horizon - 1) * scn.dt


def test_box_free_space_grid_finds_the_door_and_nothing_else():
    """The grid search goes through a door just wide enough and is cut off when the door is
    narrower than the disc (the budget test cannot pass through walls)."""
    from pdmsim.world_families import _free_space, _path_lengths

    r = 0.025 + 0.003
    for door, open_ in ((2 * r + 0.02, True), (2 * r - 0.01, False)):
        lo, hi = 0.5 - door / 2, 0.5 + door / 2
        boxes = [[0.5, lo / 2, 0.03, lo, 0.0], [0.5, (1 + hi) / 2, 0.03, 1 - hi, 0.0]]
        length = _path_lengths(_free_space(boxes, (), (), r), np.array([0.2, 0.2]), np.array([[0.8, 0.2]]))[0]
        if open_:
            straight = 2 * np.hypot(0.3, 0.3)
            assert straight <= length <= 1.1 * straight
        else:
            assert length == np.inf


@pytest.mark.parametrize("family", WORLD_FAMILIES)
def test_a_first_user_can_generate_each_world_family(family, tmp_path):
    from pdmsim.cli import main

    out = tmp_path / "s.json"
    assert main(["generate", family, "-o", str(out)]) == 0
    scn = load_scenario(out)
    assert scn.family == family and scn.n_all_obstacles > 0
