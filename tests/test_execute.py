"""Executing plans in MuJoCo: contact events, clearances, goals, frames, the JSON object."""
import json

import mujoco
import numpy as np
import pytest

from pdmsim.errors import InputError
from pdmsim.execute import TOUCH_TOL, simulate
from pdmsim.scenario import Scenario
from pdmsim.world import KIND_AGENT, KIND_OTHER, TIMESTEP, build_world

R = 0.025


def make(starts, goals, *, horizon=21, dt=0.1, vmax=1.0, obstacles=(), orad=()):
    starts, goals = np.array(starts, float), np.array(goals, float)
    n = len(starts)
    return Scenario(name="x", family="test", workspace=np.array([[0.0, 0.0], [1.0, 1.0]]),
                    horizon=horizon, dt=dt, starts=starts, goals=goals, radii=np.full(n, R),
                    vmax=np.full(n, vmax), obstacle_centers=np.array(obstacles, float).reshape(-1, 2),
                    obstacle_radii=np.array(orad, float))


def lines(points, horizon):
    """(N, horizon, 2) piecewise-linear constant-speed paths through each agent's ``points``."""
    out = []
    for pts in points:
        pts = np.asarray(pts, float)
        seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
        s = np.concatenate([[0], np.cumsum(seg)])
        q = np.linspace(0, s[-1], horizon)
        out.append(np.stack([np.interp(q, s, pts[:, 0]), np.interp(q, s, pts[:, 1])], 1))
    return np.array(out)


def test_head_on_records_an_agent_agent_contact():
    scn = make([[0.1, 0.5], [0.9, 0.5]], [[0.9, 0.5], [0.1, 0.5]], vmax=0.5)
    ex = simulate(scn, scn.straight_line())
    assert ex.contacts >= 1 and ex.contact_steps > 0
    first = ex.pairs[0]
    assert first["kind"] == "agent_agent" and first["geoms"] == ["agent_0", "agent_1"]
    # centres 0.8 apart closing at 2 * 0.4 m/s touch at |gap| = 2R: t = (0.8 - 0.05) / 0.8
    assert first["start_s"] == pytest.approx(0.75 / 0.8, abs=3 * TIMESTEP)
    assert first["end_s"] >= first["start_s"]
    assert ex.min_clearance["agent_agent"] < 0
    assert ex.goals_reached == 0 and not ex.ok
    # they block each other: the contact pushes sideways in the plane, not cap to cap
    assert ex.final_xy[0, 0] < ex.final_xy[1, 0]
    assert ex.min_clearance["agent_agent"] > -0.01


def test_walls_hold_a_plan_that_drives_through_them():
    scn = make([[0.5, 0.5]], [[0.5, 0.5]], horizon=11)
    P = lines([[[0.5, 0.5], [3.0, 0.5]]], 11)  # 25 m/s, far beyond the motor's reach
    ex = simulate(scn, P)
    assert ex.final_xy[0, 0] <= 1 - R + 0.005
    assert [p["geoms"] for p in ex.pairs] == [["agent_0", "wall_right"]]


def test_passing_apart_records_nothing_and_clearance_matches_geometry():
    # lanes 0.08 apart: surfaces 0.08 - 2R = 0.03 apart when the agents pass
    scn = make([[0.1, 0.46], [0.9, 0.54]], [[0.9, 0.46], [0.1, 0.54]], vmax=0.5,
               obstacles=[[0.5, 0.66]], orad=[0.05])
    ex = simulate(scn, scn.straight_line())
    assert ex.contacts == 0 and ex.contact_steps == 0 and ex.pairs == [] and ex.ok
    assert ex.min_clearance["agent_agent"] == pytest.approx(0.03, abs=1e-6)
    # agent 1 passes the obstacle at 0.12 between centres: 0.12 - 0.05 - R
    assert ex.min_clearance["agent_obstacle"] == pytest.approx(0.045, abs=1e-6)
    assert ex.goals_reached == 2


def test_far_apart_clearance_comes_from_the_simulated_centres():
    scn = make([[0.1, 0.2], [0.9, 0.8]], [[0.9, 0.2], [0.1, 0.8]], vmax=0.5)
    out = simulate(scn, scn.straight_line()).to_json()
    # beyond MuJoCo's gap: the lanes cross x = 0.5 together, 0.6 apart centre to centre
    assert out["min_clearance"]["agent_agent"] == pytest.approx(0.6 - 2 * scn.radii[0], abs=1e-4)
    assert out["min_clearance"]["agent_obstacle"] is None   # no obstacles: no such pair
    json.dumps(out, allow_nan=False)


def test_driving_into_a_cylinder_records_an_agent_obstacle_contact():
    scn = make([[0.2, 0.5]], [[0.7, 0.5]], obstacles=[[0.5, 0.5]], orad=[0.06])
    P = lines([[[0.2, 0.5], [0.7, 0.5]]], scn.horizon)
    ex = simulate(scn, P)
    kinds = {(tuple(p["geoms"]), p["kind"]) for p in ex.pairs}
    assert (("agent_0", "obstacle_0"), "agent_obstacle") in kinds
    assert ex.min_clearance["agent_obstacle"] < -TOUCH_TOL
    assert ex.goals_reached == 0


def test_a_held_wall_contact_is_one_event():
    # drive through the right wall and stay there: one long contact, many steps
    scn = make([[0.5, 0.5]], [[0.5, 0.5]], horizon=11)
    P = lines([[[0.5, 0.5], [1.2, 0.5]]], 11)
    ex = simulate(scn, P)
    assert ex.contacts == 1
    (ev,) = ex.pairs
    assert ev["geoms"] == ["agent_0", "wall_right"] and ev["kind"] == "agent_wall"
    assert ex.contact_steps > 200
    assert ev["end_s"] - ev["start_s"] == pytest.approx((ex.contact_steps - 1) * TIMESTEP, abs=1e-9)


def test_touching_twice_is_two_events():
    scn = make([[0.5, 0.5]], [[0.5, 0.5]], horizon=21)
    P = lines([[[0.5, 0.5], [1.1, 0.5], [0.5, 0.5], [1.1, 0.5], [0.5, 0.5]]], 21)
    ex = simulate(scn, P)
    assert ex.contacts == 2
    assert [p["geoms"][1] for p in ex.pairs] == ["wall_right", "wall_right"]
    assert ex.pairs[0]["end_s"] < ex.pairs[1]["start_s"]


def test_resting_exactly_on_the_border_is_not_contact():
    scn = make([[R, 0.5]], [[1 - R, 0.5]])
    ex = simulate(scn, scn.straight_line())
    assert ex.contacts == 0 and ex.goals_reached == 1


def test_no_floor_or_marker_contacts_ever():
    """Every contact MuJoCo reports during a run is an agent with an agent, obstacle or wall."""
    scn = make([[0.2, 0.2], [0.8, 0.2], [0.5, 0.8]], [[0.8, 0.2], [0.2, 0.2], [0.5, 0.2]],
               obstacles=[[0.5, 0.5]], orad=[0.05])
    world = build_world(scn)
    m = world.model
    d = mujoco.MjData(m)
    d.qpos[:] = world.initial_qpos()
    P = scn.straight_line()
    kinds = set()
    for k in range(400):  # drive straight across each other's markers and the obstacle
        t = k * TIMESTEP * 5
        target = np.array([np.interp(t / 2.0, [0, 1], [a, b]) for a, b in zip(P[:, 0].ravel(), P[:, -1].ravel())])
        d.ctrl[:] = 200 * (target - d.qpos) - 20 * d.qvel
        mujoco.mj_step(m, d)
        for g1, g2 in d.contact.geom:
            kinds.add(tuple(sorted((world.geom_kind[g1], world.geom_kind[g2]))))
            assert KIND_OTHER not in (world.geom_kind[g1], world.geom_kind[g2])
            assert KIND_AGENT in (world.geom_kind[g1], world.geom_kind[g2])
    assert kinds  # the agents did meet something, so the check above was exercised


def test_feasible_plan_reaches_every_goal_without_contact():
    starts = [[0.1, 0.15 + 0.1 * i] for i in range(6)]
    goals = [[0.9, 0.15 + 0.1 * i] for i in range(6)]
    scn = make(starts, goals, vmax=0.5)
    ex = simulate(scn, scn.straight_line())
    assert ex.goals_reached == 6 and ex.contacts == 0
    np.testing.assert_allclose(ex.final_xy, scn.goals, atol=1e-6)
    assert ex.sim_time_s == pytest.approx(2.0 + 0.5 + 0.004, abs=TIMESTEP)


def test_to_json_has_the_design_keys():
    scn = make([[0.1, 0.5], [0.9, 0.5]], [[0.9, 0.5], [0.1, 0.5]], vmax=0.5)
    out = simulate(scn, scn.straight_line()).to_json()
    design = {"contacts", "contact_steps", "pairs", "min_clearance", "max_tracking_error",
              "goals_reached", "sim_time_s"}
    assert design <= set(out) and set(out) - design <= {
        "n_agents", "wall_time_s", "max_servo_error", "clearance_margin", "goal_times_s",
        "tracking_errors", "tracking_bounds", "max_force", "force_limit", "max_force_ratio", "verdict"}
    assert set(out["min_clearance"]) == {"agent_agent", "agent_obstacle"}
    assert set(out["pairs"][0]) == {"geoms", "kind", "start_s", "end_s", "pos"}
    assert len(out["pairs"][0]["pos"]) == 2
    assert out["verdict"]["ok"] is False and out["verdict"]["causes"][0].startswith("contact: ")
    assert len(out["goal_times_s"]) == len(out["tracking_errors"]) == len(out["max_force"]) == 2
    assert isinstance(out["contacts"], int) and isinstance(out["sim_time_s"], float)
    json.dumps(out, allow_nan=False)


def test_frames_for_the_renderer():
    scn = make([[0.1, 0.3], [0.9, 0.7]], [[0.9, 0.3], [0.1, 0.7]], vmax=0.5)
    ex = simulate(scn, scn.straight_line(), record_every=10)
    f = len(ex.frame_times)
    assert ex.frames_qpos.shape == (f, ex.world.model.nq) and ex.frame_xy.shape == (f, 2, 2)
    np.testing.assert_allclose(np.diff(ex.frame_times), 10 * TIMESTEP)
    np.testing.assert_allclose(ex.frame_xy, ex.world.agent_xy(ex.frames_qpos))
    np.testing.assert_allclose(ex.frame_xy[0], scn.starts)
    assert f == int(np.ceil(ex.sim_time_s / TIMESTEP / 10 - 1e-9))
    assert simulate(scn, scn.straight_line()).frames_qpos is None


@pytest.mark.parametrize("bad", [np.zeros((3, 21, 2)), np.zeros((2, 21)), np.full((2, 21, 2), np.nan),
                                 np.zeros((2, 1, 2))])
def test_bad_trajectories_raise_input_error(bad):
    scn = make([[0.1, 0.5], [0.9, 0.5]], [[0.9, 0.5], [0.1, 0.5]])
    with pytest.raises(InputError):
        simulate(scn, bad)


def test_bad_record_every():
    scn = make([[0.1, 0.5]], [[0.9, 0.5]])
    with pytest.raises(InputError, match="record_every"):
        simulate(scn, scn.straight_line(), record_every=0)


# ------------------------------------------------------------------ hysteresis: touches, not flicker


def _graze(depth):
    """One agent driving past a cylinder with its path ``depth`` inside touching distance."""
    oc = [0.5, 0.5]
    y = 0.5 - (R + 0.05 - depth)
    scn = make([[0.2, y]], [[0.8, y]], horizon=31, vmax=0.5, obstacles=[oc], orad=[0.05])
    return scn, lines([[[0.2, y], [0.8, y]]], 31)


@pytest.mark.parametrize("timestep", [TIMESTEP, TIMESTEP / 2])
def test_a_continuous_graze_is_one_event_at_any_timestep(timestep):
    scn, P = _graze(0.001)
    world = build_world(scn)
    world.model.opt.timestep = timestep
    ex = simulate(scn, P, world=world)
    assert ex.contacts == 1 and ex.contact_steps > 10
    (ev,) = ex.pairs
    assert ev["geoms"] == ["agent_0", "obstacle_0"]
    # the contact point lies on the cylinder's surface, below its centre
    assert np.hypot(ev["pos"][0] - 0.5, ev["pos"][1] - 0.5) == pytest.approx(0.05, abs=1e-3)
    assert ev["pos"][1] < 0.5


def test_the_graze_flickers_without_hysteresis(monkeypatch):
    """The control: with an event ending at the first step apart, the same graze is many."""
    import pdmsim.contacts as E
    monkeypatch.setattr(E, "SEPARATION_M", E.TOUCH_TOL)
    monkeypatch.setattr(E, "SEPARATION_S", 1e-9)
    scn, P = _graze(0.001)
    assert simulate(scn, P).contacts > 3


def test_pressed_into_a_wall_is_one_event():
    # a realistic robot (amax) asked to stand 1 mm inside the right wall for the whole run
    x = 1 - R + 0.001
    scn = make([[0.6, 0.5]], [[x, 0.5]], horizon=21, vmax=0.5)
    scn = Scenario(**{**scn.__dict__, "amax": np.array([2.0])})
    u = 0.5 - 0.5 * np.cos(np.pi * np.linspace(0, 1, 12))
    P = np.concatenate([0.6 + (x - 0.6) * u, np.full(9, x)])
    P = np.stack([P, np.full(21, 0.5)], 1)[None]
    ex = simulate(scn, P, settle_s=1.0)
    assert ex.contacts == 1 and ex.contact_steps > 300
    assert ex.pairs[0]["geoms"] == ["agent_0", "wall_right"]
    assert ex.pairs[0]["pos"][0] == pytest.approx(1.0, abs=1e-3)


def test_an_old_file_without_amax_behaves_as_before(write_json):
    """No amax: no acceleration family, the 8 ms tracker's bound and its strong motors, so a
    plan that starts and stops at full speed in one step is still followed within the bound."""
    from conftest import scenario_dict
    from controllers.tracker import BLEND_S, FORCE_HEADROOM
    from pdmsim.constraints import check
    from pdmsim.scenario import load_scenario
    d = scenario_dict(obstacles=[])
    d["agents"] = d["agents"][:1]
    scn = load_scenario(write_json(d))
    assert not scn.has_amax.any()
    P = scn.straight_line()                      # 0.4 m/s from the first step to the last
    rep = check(scn, P)
    assert rep.feasible and "acceleration" not in rep.constraints
    world = build_world(scn)
    np.testing.assert_allclose(world.force_limit, FORCE_HEADROOM * world.mass * 2 * 0.8 / BLEND_S)
    ex = simulate(scn, P, world=world)
    np.testing.assert_allclose(ex.tracking_bounds, 0.8 * BLEND_S / 4 + 1e-4)
    assert ex.ok and ex.max_force_ratio < 1.0 and ex.max_tracking_error <= ex.tracking_bounds[0]


# ------------------------------------------------------------ boxes and moving cylinders


def _shapes_scenario(obstacles, agents, horizon=31):
    from conftest import scenario_dict
    return Scenario.from_dict(scenario_dict(horizon=horizon, obstacles=obstacles, agents=agents))


def _smooth(scn):
    """(N, H, 2) rest-to-rest straight lines (cosine profile): within vmax and amax."""
    u = 0.5 - 0.5 * np.cos(np.pi * np.linspace(0, 1, scn.horizon))
    return scn.starts[:, None] * (1 - u[None, :, None]) + scn.goals[:, None] * u[None, :, None]


AGENT = {"radius": 0.05, "vmax": 0.8, "amax": 3.0}


def test_a_plan_that_ignores_a_mover_is_caught_by_check_and_simulate(tmp_path):
    """The robot crosses the arena at y = 0.5; a cylinder comes down x = 0.5 and is there
    when the robot is (t = 1.5 s). check exits 1 on the plan, simulate records the contact
    with the mover's geom and exits 1; the same cylinder 0.3 s later misses both."""
    from pdmsim.cli import main
    from pdmsim.constraints import check
    from pdmsim.fileio import write_json_atomic

    agent = {"start": [0.1, 0.5], "goal": [0.9, 0.5], **AGENT}
    for t_mid, hits in ((1.5, True), (0.4, False)):
        mover = {"center": [0.5, 0.95], "radius": 0.04,
                 "path": [[0.0, 0.5, 0.95], [t_mid, 0.5, 0.5], [t_mid + 0.5, 0.5, 0.05]]}
        scn = _shapes_scenario([{"center": [0.2, 0.85], "radius": 0.03}, mover], [agent])
        P = _smooth(scn)
        rep = check(scn, P)
        ex = simulate(scn, P)
        assert rep.feasible == (not hits) and ex.ok == (not hits), (rep.details, ex.causes)
        if hits:
            assert any("agent 0 hits obstacle 1 in continuous time" in line for line in rep.details)
            first = ex.pairs[0]
            assert first["geoms"] == ["agent_0", "obstacle_1"] and first["kind"] == "agent_obstacle"
            assert 1.2 < first["start_s"] < 1.5     # when the mover reaches the robot's lane
            assert np.hypot(first["pos"][0] - 0.5, first["pos"][1] - 0.5) < 0.1
            sp, pp = tmp_path / "s.json", tmp_path / "p.json"
            write_json_atomic(sp, scn.to_dict())
            write_json_atomic(pp, {"format": "pdmsim.plan/1", "scenario": scn.name, "method": "straight",
                                   "dt": scn.dt, "trajectories": P.tolist(), "info": {}})
            assert main(["check", str(sp), str(pp)]) == 1
            assert main(["simulate", str(sp), str(pp)]) == 1
        else:
            assert ex.contacts == 0 and ex.min_clearance["agent_obstacle"] > 0


def test_movers_follow_their_paths_in_mujoco():
    """A robot waits on its start while a cylinder sweeps past 1 cm away: no contact, and
    MuJoCo's smallest reported clearance is that 1 cm (the mover really was there)."""
    agent = {"start": [0.5, 0.5], "goal": [0.5, 0.5], **AGENT}
    y = 0.5 + 0.05 + 0.04 + 0.01
    mover = {"center": [0.1, y], "radius": 0.04, "path": [[0.2, 0.1, y], [1.2, 0.9, y]]}
    scn = _shapes_scenario([mover], [agent])
    ex = simulate(scn, _smooth(scn), record_every=25)
    assert ex.contacts == 0
    assert ex.min_clearance["agent_obstacle"] == pytest.approx(0.01, abs=2e-4)
    np.testing.assert_allclose(ex.frame_movers, scn.mover_centers(ex.frame_times))


@pytest.mark.parametrize("angle", [0.0, 0.6])
def test_driving_into_a_box_is_an_agent_obstacle_contact_and_passing_it_is_not(angle):
    agent = {"start": [0.1, 0.5], "goal": [0.9, 0.5], **AGENT}
    for dy, hits in ((0.0, True), (0.3, False)):
        box = {"shape": "box", "center": [0.5, 0.5 + dy], "size": [0.1, 0.2], "angle": angle}
        scn = _shapes_scenario([{"center": [0.2, 0.1], "radius": 0.02}, box], [agent])
        ex = simulate(scn, _smooth(scn))
        assert (ex.contacts > 0) == hits
        if hits:
            assert ex.pairs[0]["geoms"] == ["agent_0", "obstacle_1"]
            assert ex.pairs[0]["pos"][0] < 0.5           # on the box's near face
        else:
            from pdmsim.geometry import box_signed_distance
            gap = float(box_signed_distance(_smooth(scn)[0], scn.boxes).min()) - 0.05
            assert ex.min_clearance["agent_obstacle"] == pytest.approx(gap, abs=3e-3)


def test_check_and_simulate_number_obstacles_alike():
    """Four robots in lanes, each driving through one obstacle of a different kind, listed
    in the file in mixed order: check's pairs and simulate's contact pairs are the same."""
    from pdmsim.constraints import check

    ys = (0.2, 0.4, 0.6, 0.8)
    agents = [{"start": [0.1, y], "goal": [0.9, y], **AGENT} for y in ys]
    obstacles = [
        {"center": [0.5, 0.95], "radius": 0.03, "path": [[0.0, 0.5, 0.95], [1.5, 0.5, 0.8], [2.0, 0.5, 0.8]]},
        {"shape": "box", "center": [0.5, 0.4], "size": [0.04, 0.06], "angle": 0.4},
        {"center": [0.5, 0.2], "radius": 0.03},
        {"shape": "box", "center": [0.5, 0.6], "size": [0.05, 0.05]},
    ]
    scn = _shapes_scenario(obstacles, agents)
    P = _smooth(scn)
    rep = check(scn, P, max_details=100)
    chk = {(int(line.split()[1]), int(line.split("obstacle ")[1].split()[0]))
           for line in rep.details if "hits obstacle" in line}
    ex = simulate(scn, P)
    sim = {(int(p["geoms"][0].split("_")[1]), int(p["geoms"][1].split("_")[1]))
           for p in ex.pairs if p["kind"] == "agent_obstacle"}
    assert chk == {(0, 2), (1, 1), (2, 3), (3, 0)}
    assert sim == chk


def test_a_planted_collision_among_256_agents_is_caught_and_only_it():
    # 256 agents on a 16 x 16 grid (pitch 0.1 m: neighbours 0.05 m apart, at the edge of the
    # clearance gap) hold their starts; agent 0 drives into its right-hand neighbour and agent
    # 255 into a cylinder beside it. Exactly those two pairs must be reported.
    side, pitch = 16, 0.1
    ij = np.array([(k % side, k // side) for k in range(side * side)], float)
    starts = 0.1 + ij * pitch
    ws = np.array([[0.0, 0.0], [0.2 + (side - 1) * pitch, 0.2 + (side - 1) * pitch]])
    obstacle = starts[255] + [0.0, 0.08]
    n, H = len(starts), 11
    scn = Scenario(name="grid256", family="test", workspace=ws, horizon=H, dt=0.1, starts=starts,
                   goals=starts.copy(), radii=np.full(n, R), vmax=np.full(n, 1.0),
                   obstacle_centers=obstacle[None], obstacle_radii=np.array([0.04]))
    plan = np.repeat(starts[:, None], H, axis=1)
    out = np.sin(np.linspace(0, np.pi, H))[:, None]  # out and back to the start
    plan[0] = starts[0] + out * [0.06, 0.0]        # 0.01 m into agent 1
    plan[255] = starts[255] + out * [0.0, 0.03]    # 0.015 m into the cylinder
    ex = simulate(scn, plan)
    got = sorted((p["geoms"][0], p["geoms"][1], p["kind"]) for p in ex.pairs)
    assert got == [("agent_0", "agent_1", "agent_agent"), ("agent_255", "obstacle_0", "agent_obstacle")]
    assert ex.contacts == 2 and not ex.ok
    assert ex.min_clearance["agent_agent"] < -TOUCH_TOL and ex.min_clearance["agent_obstacle"] < -TOUCH_TOL
