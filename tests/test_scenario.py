import copy
import json

import numpy as np
import pytest

from pdmsim.errors import InputError
from pdmsim.scenario import Scenario, load_scenario, save_scenario
from conftest import scenario_dict


def test_round_trip(tmp_path):
    s = Scenario.from_dict(scenario_dict())
    save_scenario(s, tmp_path / "s.json")
    s2 = load_scenario(tmp_path / "s.json")
    assert s2.to_dict() == s.to_dict()
    assert s2.starts.shape == (2, 2) and s2.obstacle_radii.shape == (1,)
    line = s.straight_line()
    assert line.shape == (2, 21, 2)
    np.testing.assert_allclose(line[:, 0], s.starts)
    np.testing.assert_allclose(line[:, -1], s.goals)


def _with_agent(i, **over):
    d = scenario_dict()
    d["agents"][i].update(over)
    return d


BAD = [
    ("wrong format", scenario_dict(format="pdmsim.scenario/2"), "format"),
    ("unknown key", {**scenario_dict(), "extra": 1}, "unknown key 'extra'"),
    ("missing key", {k: v for k, v in scenario_dict().items() if k != "dt"}, "missing key 'dt'"),
    ("unknown agent key", _with_agent(1, speed=1.0), "agent 1: unknown key 'speed'"),
    ("zero radius", _with_agent(0, radius=0.0), "agent 0: radius"),
    ("negative vmax", _with_agent(1, vmax=-1.0), "agent 1: vmax"),
    ("zero dt", scenario_dict(dt=0), "dt"),
    ("horizon 1", scenario_dict(horizon=1), "horizon"),
    ("float horizon", scenario_dict(horizon=10.5), "horizon"),
    ("string number", _with_agent(0, radius="0.1"), "agent 0: radius"),
    ("overlapping starts", _with_agent(1, start=[0.15, 0.5]), "agent 0: start overlaps the start of agent 1"),
    ("overlapping goals", _with_agent(1, goal=[0.85, 0.5]), "goal overlaps the goal of agent 1"),
    ("start in obstacle", _with_agent(1, start=[0.5, 0.8]), "agent 1: start overlaps obstacle 0"),
    ("goal outside", _with_agent(0, goal=[0.98, 0.5]), "agent 0: goal"),
    ("goal too far", _with_agent(0, vmax=0.1), "agent 0: goal is"),
    ("bad obstacle", scenario_dict(obstacles=[{"center": [0.5, 0.8]}]), "obstacle 0: missing key 'radius'"),
    ("bad workspace", scenario_dict(workspace=[[0, 0], [0, 1]]), "workspace"),
    # limits: each message names the limit
    ("huge dt", scenario_dict(dt=1e300), "dt: 1e+300 is outside the limit |x| <= 1e+06"),
    ("tiny dt", scenario_dict(dt=1e-9), "dt: must be at least 0.0001 s"),
    ("huge vmax", _with_agent(0, vmax=1e308), "agent 0: vmax"),
    ("huge corner", scenario_dict(workspace=[[0, 0], [1e308, 1]]), "limit |x| <= 1e+06"),
    ("huge integer", _with_agent(0, start=[10**400, 0.5]), "an integer of 1329 bits"),
    ("long horizon", scenario_dict(horizon=10**5), "horizon: must be between 2 and 10000"),
    ("too many obstacles", scenario_dict(obstacles=[{"center": [0.5, 0.85], "radius": 1e-4}] * 501),
     "more than the limit 500"),
    ("tiny radius for the workspace", _with_agent(0, radius=1e-5), "10000 times the smallest agent radius"),
]


def test_refuses_nan_and_malformed_json(write_json):
    text = json.dumps(scenario_dict()).replace("0.05,", "NaN,", 1)
    with pytest.raises(InputError, match="non-finite"):
        load_scenario(write_json(text))
    with pytest.raises(InputError, match="malformed JSON"):
        load_scenario(write_json('{"format": '))
    with pytest.raises(InputError, match="no such file"):
        load_scenario("/nonexistent/s.json")


def test_validate_catches_scenarios_built_in_code():
    s = Scenario.from_dict(scenario_dict())
    bad = copy.copy(s)
    object.__setattr__(bad, "radii", np.array([0.05, -1.0]))
    with pytest.raises(InputError, match="agent 1: radius"):
        bad.validate()


def test_refuses_deep_nesting_and_files_that_are_not_files(write_json, tmp_path):
    deep = write_json("[" * 100_000 + "]" * 100_000, "deep.json")
    with pytest.raises(InputError, match="nested too deeply"):
        load_scenario(deep)
    with pytest.raises(InputError, match="not a regular file"):
        load_scenario("/dev/zero")
    with pytest.raises(InputError, match="is a folder"):
        load_scenario(tmp_path)


# ---------------------------------------------------------------- the optional amax


def _with_amax(*values):
    d = scenario_dict()
    for a, v in zip(d["agents"], values):
        if v is not None:
            a["amax"] = v
    return d


def test_amax_is_optional_and_round_trips(tmp_path):
    old = Scenario.from_dict(scenario_dict())
    assert np.all(np.isinf(old.amax)) and not old.has_amax.any()
    assert all("amax" not in a for a in old.to_dict()["agents"])  # an old file stays as it was
    s = Scenario.from_dict(_with_amax(2.0, None))
    assert s.amax[0] == 2.0 and np.isinf(s.amax[1])
    assert s.has_amax.tolist() == [True, False]
    np.testing.assert_allclose(s.accel_limits[0], 2.0 * 0.1 ** 2)
    save_scenario(s, tmp_path / "a.json")
    d = json.loads((tmp_path / "a.json").read_text())
    assert d["agents"][0]["amax"] == 2.0 and "amax" not in d["agents"][1]
    assert load_scenario(tmp_path / "a.json").to_dict() == s.to_dict()


@pytest.mark.parametrize("value,needle", [(0.0, "must be positive"), (-1.0, "must be positive"),
                                          ("2", "expected a number"), (True, "expected a number")])
def test_refuses_bad_amax(value, needle):
    with pytest.raises(InputError, match=f"s.json: agent 1: amax: {needle}"):
        Scenario.from_dict(_with_amax(2.0, value), source="s.json")


def test_refuses_non_finite_amax(write_json):
    text = json.dumps(_with_amax(2.0, 12345.5)).replace("12345.5", "Infinity")
    with pytest.raises(InputError, match="non-finite"):
        load_scenario(write_json(text))
    with pytest.raises(InputError, match="agent 1: amax: non-finite"):
        Scenario.from_dict(_with_amax(2.0, float("inf")))


def test_rest_to_rest_time_profiles():
    from pdmsim.scenario import rest_to_rest_time
    # triangular: d = a (T/2)^2 -> T = 2 sqrt(d / a); trapezoidal: d / v + v / a
    assert rest_to_rest_time(0.1, 1.0, 10.0) == pytest.approx(2 * np.sqrt(0.01))
    assert rest_to_rest_time(0.8, 0.5, 2.0) == pytest.approx(0.8 / 0.5 + 0.5 / 2.0)
    assert rest_to_rest_time(0.8, 0.5, np.inf) == pytest.approx(1.6)
    # continuous at the switch d = v^2 / a
    assert rest_to_rest_time(0.125, 0.5, 2.0) == pytest.approx(0.5)


def test_refuses_a_goal_too_far_under_both_limits():
    # 0.8 m in (H-1) dt = 2 s: enough at vmax 0.8 alone (1 s), and with amax 2.0
    # (0.8 / 0.8 + 0.8 / 2 = 1.4 s), not with amax 0.5 (triangular: 2 sqrt(0.8 / 0.5) = 2.53 s)
    Scenario.from_dict(_with_amax(2.0, 2.0))
    with pytest.raises(InputError, match="agent 0: amax: the goal is 0.8 m away, which takes at least 2.53 s"):
        Scenario.from_dict(_with_amax(0.5, None), source="s.json")


# ---------------------------------------------------------------- boxes and moving cylinders

BOX = {"shape": "box", "center": [0.5, 0.2], "size": [0.3, 0.05], "angle": 0.25}
MOVER = {"center": [0.3, 0.85], "radius": 0.03, "path": [[0.0, 0.3, 0.85], [1.0, 0.7, 0.85], [1.5, 0.7, 0.9]]}


def _obstacles(*obs):
    return scenario_dict(obstacles=[{"center": [0.5, 0.85], "radius": 0.05}, *obs])


def test_boxes_and_movers_round_trip_in_file_order(tmp_path):
    s = Scenario.from_dict(_obstacles(MOVER, BOX))
    assert (s.n_obstacles, s.n_boxes, s.n_movers, s.n_all_obstacles) == (1, 1, 1, 3)
    assert s.cylinder_ids.tolist() == [0] and s.mover_ids.tolist() == [1] and s.box_ids.tolist() == [2]
    np.testing.assert_allclose(s.boxes[0], [0.5, 0.2, 0.3, 0.05, 0.25])
    save_scenario(s, tmp_path / "s.json")
    d = json.loads((tmp_path / "s.json").read_text())
    assert d["obstacles"][1]["path"] == MOVER["path"] and d["obstacles"][2]["shape"] == "box"
    assert load_scenario(tmp_path / "s.json").to_dict() == s.to_dict()
    # rests at the first point before t0, moves linearly, rests at the last after the last time
    np.testing.assert_allclose(s.mover_centers([0.0, 0.5, 1.25, 9.0])[:, 0],
                               [[0.3, 0.85], [0.5, 0.85], [0.7, 0.875], [0.7, 0.9]])
    # the angle defaults to 0; "shape": "cylinder" is a cylinder
    s2 = Scenario.from_dict(_obstacles({k: v for k, v in BOX.items() if k != "angle"},
                                       {"shape": "cylinder", "center": [0.2, 0.2], "radius": 0.02}))
    assert s2.boxes[0, 4] == 0.0 and s2.n_obstacles == 2 and s2.cylinder_ids.tolist() == [0, 2]


def test_old_scenarios_read_as_before():
    s = Scenario.from_dict(scenario_dict())
    assert s.n_boxes == 0 and s.n_movers == 0 and s.obstacle_ids.tolist() == [0]
    assert s.to_dict() == scenario_dict()


def _box(**over):
    return _obstacles({**BOX, **over})


def _mover(**over):
    return _obstacles({**MOVER, **over})


BAD_SHAPES = [
    ("zero width", _box(size=[0.0, 0.1]), "obstacle 1: size: must be positive"),
    ("negative height", _box(size=[0.1, -0.1]), "obstacle 1: size: must be positive"),
    ("size of one", _box(size=[0.1]), "obstacle 1: size: expected [w, h]"),
    ("box with radius", _box(radius=0.1), "obstacle 1: unknown key 'radius'"),
    ("box with path", _box(path=[[0, 0.5, 0.2]]), "obstacle 1: unknown key 'path'"),
    ("box without size", _obstacles({"shape": "box", "center": [0.5, 0.2]}), "obstacle 1: missing key 'size'"),
    ("string angle", _box(angle="0.1"), "obstacle 1: angle: expected a number"),
    ("unknown shape", _box(shape="triangle"), "obstacle 1: shape: expected 'cylinder' or 'box'"),
    ("equal times", _mover(path=[[0.0, 0.3, 0.85], [0.0, 0.5, 0.85]]),
     "obstacle 1: path: point 1: times must increase"),
    ("decreasing times", _mover(path=[[0.0, 0.3, 0.85], [1.0, 0.5, 0.85], [0.5, 0.5, 0.8]]),
     "obstacle 1: path: point 2: times must increase"),
    ("negative time", _mover(path=[[-1.0, 0.3, 0.85]]), "obstacle 1: path: point 0: time -1 s is before"),
    ("center off the path", _mover(center=[0.31, 0.85]), "obstacle 1: center: [0.31, 0.85] must equal the path's first point"),
    ("empty path", _mover(path=[]), "obstacle 1: path: expected a non-empty list"),
    ("short point", _mover(path=[[0.0, 0.3]]), "obstacle 1: path: point 0: expected [t, x, y]"),
    ("string in path", _mover(path=[[0.0, "0.3", 0.85]]), "obstacle 1: path: point 0: expected a number"),
    ("long path", _mover(path=[[0.001 * k, 0.3, 0.85] for k in range(1001)]), "more than the limit 1000"),
    ("start in a box", _box(center=[0.1, 0.45], angle=0.0), "agent 0: start overlaps obstacle 1"),
    ("goal in a box", {**_box(center=[0.1, 0.25], size=[0.05, 0.05]),
                       "agents": [scenario_dict()["agents"][0], {**scenario_dict()["agents"][1], "goal": [0.1, 0.3]}]},
     "agent 1: goal overlaps obstacle 1"),
    ("start in a mover at t = 0", _mover(center=[0.1, 0.55], path=[[0.0, 0.1, 0.55], [1.0, 0.5, 0.85]]),
     "agent 0: start overlaps obstacle 1 at t = 0 s"),
    ("goal in a mover at the end", _mover(path=[[0.0, 0.3, 0.85], [1.5, 0.9, 0.53]]),
     "agent 0: goal overlaps obstacle 1 at t = 2 s"),
]


@pytest.mark.parametrize("label,d,needle", BAD + BAD_SHAPES, ids=[b[0] for b in BAD + BAD_SHAPES])
def test_refuses_bad_input(label, d, needle):
    """Every bad field, cylinders' and agents' (BAD) and boxes' and movers' (BAD_SHAPES): one
    line naming the file first."""
    with pytest.raises(InputError) as err:
        Scenario.from_dict(d, source="s.json")
    msg = str(err.value)
    assert "\n" not in msg and msg.startswith("s.json: ")
    assert needle in msg


def test_refuses_nan_in_a_box_and_a_path(write_json):
    nan = float("nan")
    for obs, field in ((_box(angle=nan), "angle"), (_box(size=[0.1, nan]), "size"),
                       (_mover(path=[[0.0, 0.3, 0.85], [nan, 0.5, 0.85]]), "path: point 1")):
        with pytest.raises(InputError, match=f"obstacle 1: {field}: non-finite"):
            Scenario.from_dict(obs)
        with pytest.raises(InputError, match="non-finite"):   # the file reader refuses NaN first
            load_scenario(write_json(json.dumps(obs).replace("NaN", "NaN")))


def test_a_mover_that_passes_through_a_start_later_is_valid():
    """Only t = 0 (starts) and the end (goals) are validated: the rest is the planner's job."""
    s = Scenario.from_dict(_mover(path=[[0.0, 0.3, 0.85], [0.5, 0.1, 0.5], [1.0, 0.3, 0.85]]))
    assert s.n_movers == 1


def test_planners_without_support_refuse_boxes_and_movers():
    from pdmsim.scenario import require_obstacle_kinds

    plain = Scenario.from_dict(scenario_dict())
    require_obstacle_kinds(plain, "pp")      # cylinders: nothing to refuse
    with pytest.raises(InputError, match=r"^pp: box obstacles are not supported yet \(obstacle 1 is a box\)$"):
        require_obstacle_kinds(Scenario.from_dict(_box()), "pp")
    with pytest.raises(InputError, match=r"^pdm: moving obstacles are not supported yet \(obstacle 1 moves\)$"):
        require_obstacle_kinds(Scenario.from_dict(_mover()), "pdm")
    require_obstacle_kinds(Scenario.from_dict(_box()), "check", boxes=True)
    require_obstacle_kinds(Scenario.from_dict(_mover()), "check", movers=True)
