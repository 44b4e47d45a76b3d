"""The plan picture: a PNG with the obstacles, each agent's start, goal and path where they are."""
import imageio.v3 as iio
import numpy as np
import pytest
from conftest import scenario_dict

from pdmsim import plot
from pdmsim.errors import InputError
from pdmsim.scenario import Scenario


@pytest.fixture(scope="module")
def scn():
    return Scenario.from_dict(scenario_dict())


def bent(scn):
    """(2, H, 2): the two agents swap along arcs bulging 0.15 m up (agent 0) and down (agent 1)."""
    t = scn.straight_line()
    bulge = 0.15 * np.sin(np.linspace(0.0, np.pi, scn.horizon))
    t[0, :, 1] += bulge
    t[1, :, 1] -= bulge
    return t


def to_pixel(fig, img, x, y):
    """(row, col) in the saved image ``img`` of data point (x, y) of ``fig``'s axes."""
    px, py = fig.axes[0].transData.transform((x, y))
    return int(round(img.shape[0] - py)), int(round(px))


def near(px, rgb, tol=30):
    return np.abs(px[:3].astype(int) - np.round(np.asarray(rgb[:3]) * 255)).max() <= tol


def test_png_shows_the_plan(scn, tmp_path):
    traj = bent(scn)
    out = plot.plot_plan(scn, traj, tmp_path / "plan.png", title="two agents")
    assert out == tmp_path / "plan.png"
    img = iio.imread(out)
    fig = plot.plan_figure(scn, traj, title="two agents")  # same geometry, to locate things
    fig.canvas.draw()  # fixes the layout exactly as saving does
    w_in, h_in = fig.get_size_inches()
    assert img.shape[:2] == (round(h_in * fig.dpi), round(w_in * fig.dpi))
    assert img[..., :3].std() > 5
    grey = np.array([0.55] * 3)
    assert near(img[to_pixel(fig, img, 0.5, 0.85 - 0.035)], grey)  # obstacle: filled grey
    assert img[to_pixel(fig, img, 0.5, 0.85)][:3].max() > 200 or \
        img[to_pixel(fig, img, 0.5, 0.85)][:3].max() < 80  # its number (white, dark casing)
    for i in range(2):
        color = plot.agent_color(i)
        mid = traj[i, scn.horizon // 2]
        assert near(img[to_pixel(fig, img, *mid)], color, tol=60), (i, mid)  # on the path
        assert not near(img[to_pixel(fig, img, mid[0], 0.5)], color, tol=60)  # off it
    # goal: a lightly filled disc with a cross (agent 0's goal is at 0.9, 0.5, radius 0.05)
    inside = img[to_pixel(fig, img, 0.9, 0.5 + 0.02)][:3].astype(int)
    assert inside.min() > 150 and inside.max() < 255
    assert near(img[to_pixel(fig, img, 0.9 + 0.02, 0.5 + 0.02)], plot.agent_color(0), tol=60)
    # the workspace corner is on the black box line
    assert img[to_pixel(fig, img, 0.0, 0.0)][:3].max() < 80
    assert sorted(p.name for p in tmp_path.iterdir()) == ["plan.png"]


def test_paths_change_the_picture(scn, tmp_path):
    a = iio.imread(plot.plot_plan(scn, bent(scn), tmp_path / "a.png"))
    b = iio.imread(plot.plot_plan(scn, scn.straight_line(), tmp_path / "b.png"))
    assert a.shape == b.shape and np.abs(a.astype(int) - b.astype(int)).sum() > 0


def test_many_agents_get_distinct_colors():
    import colorsys

    colors = np.array([plot.agent_color(i)[:3] for i in range(64)])
    d = np.linalg.norm(colors[:, None] - colors[None], axis=2)
    assert d[np.triu_indices(64, 1)].min() > 0.01
    assert np.all((0 <= colors) & (colors <= 1))
    # no agent is red: red marks problems (collision and contact rings)
    for c in colors:
        h, s, v = colorsys.rgb_to_hsv(*c)
        assert not (s > 0.5 and v > 0.5 and min(h, 1 - h) < 0.05), c


def test_bad_input_leaves_no_file(scn, tmp_path):
    with pytest.raises(InputError, match=r"trajectories must have shape \(N = 2, H, 2\)"):
        plot.plot_plan(scn, np.zeros((3, scn.horizon, 2)), tmp_path / "p.png")
    bad = bent(scn)
    bad[1, 4, 0] = np.inf
    with pytest.raises(InputError, match=r"agent 1: trajectory is not finite"):
        plot.plot_plan(scn, bad, tmp_path / "p.png")
    with pytest.raises(InputError, match=r"unsupported image format '.jpeg'"):
        plot.plot_plan(scn, bent(scn), tmp_path / "p.jpeg")
    blocker = tmp_path / "file.txt"
    blocker.write_text("x")
    with pytest.raises(InputError, match=r"does not exist"):
        plot.plot_plan(scn, bent(scn), blocker / "p.png")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file.txt"]


def crossing_scenario():
    """Two agents whose straight lines cross head-on through the middle, past obstacle 1."""
    from conftest import scenario_dict

    return Scenario.from_dict(scenario_dict(
        agents=[{"start": [0.1, 0.5], "goal": [0.9, 0.5], "radius": 0.05, "vmax": 0.8},
                {"start": [0.5, 0.1], "goal": [0.5, 0.9], "radius": 0.05, "vmax": 0.8}],
        obstacles=[{"center": [0.85, 0.15], "radius": 0.05}, {"center": [0.3, 0.5], "radius": 0.04}]))


def test_marks_are_where_check_finds_collisions():
    from pdmsim.constraints import check
    from pdmsim.plot_marks import violation_marks

    scn = crossing_scenario()
    traj = scn.straight_line()
    report = check(scn, traj)
    marks = violation_marks(scn, traj)
    pairs = {(m.kind, m.i, m.j) for m in marks if m.kind in ("agent_agent", "agent_obstacle")}
    # one mark per colliding pair: as many as the referee's continuous collisions
    assert len(pairs) == report.continuous_collisions == 2
    assert pairs == {("agent_agent", 0, 1), ("agent_obstacle", 0, 1)}
    aa = next(m for m in marks if m.kind == "agent_agent")
    assert np.allclose(aa.xy, (0.5, 0.5), atol=0.03) and aa.depth > 0.05
    ao = next(m for m in marks if m.kind == "agent_obstacle")
    assert np.allclose(ao.xy, (0.3, 0.5), atol=0.03)  # agent 0 at the obstacle's centre
    # a feasible plan gets no mark
    from planners.registry import plan

    detour = plan("pp", scn, seed=0).trajectories
    assert check(scn, detour).feasible and violation_marks(scn, detour) == []


def test_speed_and_endpoint_marks():
    from pdmsim.plot_marks import violation_marks

    scn = crossing_scenario()
    traj = scn.straight_line()
    traj[1, 5, 0] = 0.8   # agent 1 jumps 0.3 m sideways at waypoint 5 and back
    traj[1, -1, 1] = 0.8  # and stops 0.1 m short of its goal
    marks = {(m.kind, m.i): m for m in violation_marks(scn, traj)}
    assert marks[("velocity", 1)].xy[0] == pytest.approx(0.8)
    assert marks[("endpoints", 1)].xy == pytest.approx((0.5, 0.8))


def test_infeasible_plot_draws_red_rings(tmp_path):
    scn = crossing_scenario()
    traj = scn.straight_line()
    marked = iio.imread(plot.plot_plan(scn, traj, tmp_path / "m.png"))
    plain = iio.imread(plot.plot_plan(scn, traj, tmp_path / "p.png", marks=False))
    fig = plot.plan_figure(scn, traj)
    fig.canvas.draw()
    # a ring of 1.45 radii around the head-on contact at (0.5, 0.5): on it red, not without
    row, col = to_pixel(fig, marked, 0.5 + 1.45 * 0.05, 0.5)
    patch = marked[row - 2: row + 3, col - 2: col + 3, :3].reshape(-1, 3).astype(int)
    assert any(r > 180 and g < 60 and b < 60 for r, g, b in patch)
    patch = plain[row - 2: row + 3, col - 2: col + 3, :3].reshape(-1, 3).astype(int)
    assert not any(r > 180 and g < 60 and b < 60 for r, g, b in patch)
    # a start is hollow: the page shows inside agent 1's start circle, off its number and path
    assert marked[to_pixel(fig, marked, 0.5 - 0.025, 0.1 - 0.025)][:3].min() > 230


def test_long_title_and_legend_stay_inside_the_figure():
    scn = crossing_scenario()
    title = "a-very-long-scenario-name-0003 - straight: INFEASIBLE (143 violations, " \
            "12 continuous collisions), path length 2.812 m"
    fig = plot.plan_figure(scn, scn.straight_line(), title=title)
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    box = fig.bbox
    for artist in [fig._suptitle, *fig.legends]:
        bb = artist.get_window_extent(renderer)
        assert bb.x0 >= box.x0 - 0.5 and bb.x1 <= box.x1 + 0.5, artist
        assert bb.y0 >= box.y0 - 0.5 and bb.y1 <= box.y1 + 0.5, artist
    assert fig._suptitle.get_text().replace("\n", " ") == title
    legend = [t.get_text() for t in fig.legends[0].get_texts()]
    assert "collision (check)" in legend and "start (agent no.)" in legend


def test_obstacles_and_starts_are_numbered():
    scn = crossing_scenario()
    fig = plot.plan_figure(scn, scn.straight_line())
    texts = {(t.get_text(), tuple(np.round(t.get_position(), 3))) for t in fig.axes[0].texts}
    assert ("0", (0.85, 0.15)) in texts and ("1", (0.3, 0.5)) in texts  # obstacles
    assert ("0", (0.1, 0.5)) in texts and ("1", (0.5, 0.1)) in texts    # agents at their starts
    top = max(p.get_zorder() for p in fig.axes[0].patches)
    assert all(t.get_zorder() > top for t in fig.axes[0].texts)  # no disc drawn over a number


def boxes_and_movers():
    """Three agents crossing the middle; a cylinder (0), a rotated box (1), a moving
    cylinder (2) that crosses the middle at t = 2 s, a box (3) on agent 2's line."""
    from conftest import scenario_dict

    agents = [{"start": [0.1, 0.5], "goal": [0.9, 0.5], "radius": 0.04, "vmax": 0.5},
              {"start": [0.5, 0.1], "goal": [0.5, 0.9], "radius": 0.04, "vmax": 0.5},
              {"start": [0.1, 0.9], "goal": [0.9, 0.1], "radius": 0.04, "vmax": 0.5}]
    obstacles = [{"center": [0.3, 0.25], "radius": 0.06},
                 {"shape": "box", "center": [0.7, 0.7], "size": [0.3, 0.06], "angle": 0.6},
                 {"center": [0.2, 0.7], "radius": 0.05,
                  "path": [[0.0, 0.2, 0.7], [1.0, 0.2, 0.7], [3.0, 0.8, 0.3]]},
                 {"shape": "box", "center": [0.75, 0.3], "size": [0.05, 0.2]}]
    return Scenario.from_dict(scenario_dict(agents=agents, obstacles=obstacles, horizon=41))


def test_marks_cover_boxes_and_movers_with_the_file_numbering():
    from pdmsim.constraints import check
    from pdmsim.plot_marks import violation_marks

    scn = boxes_and_movers()
    traj = scn.straight_line()
    report = check(scn, traj)
    marks = [m for m in violation_marks(scn, traj) if m.kind in ("agent_agent", "agent_obstacle")]
    assert len(marks) == report.continuous_collisions == 7
    obstacle = {(m.i, m.j): m for m in marks if m.kind == "agent_obstacle"}
    assert set(obstacle) == {(0, 2), (1, 2), (2, 2), (2, 3)}  # the mover is 2, the box 3
    for i in range(3):  # the mover meets every agent in the middle at t = 2 s
        assert np.allclose(obstacle[(i, 2)].xy, (0.5, 0.5), atol=1e-6)
        assert obstacle[(i, 2)].time == pytest.approx(2.0)
    box = obstacle[(2, 3)]  # agent 2 crosses box 3's long axis at x = 0.75
    assert abs(box.xy[0] - 0.75) < 0.02 and box.depth == pytest.approx(0.065, abs=1e-6)
    # the referee's messages number them the same way
    lines = check(scn, traj, max_details=100).details
    assert any("agent 2 hits obstacle 3" in d for d in lines)
    assert any("agent 1 hits obstacle 2" in d for d in lines)


def test_plot_draws_boxes_and_mover_snapshots(tmp_path):
    from matplotlib.patches import Polygon

    scn = boxes_and_movers()
    fig = plot.plan_figure(scn, scn.straight_line())
    ax = fig.axes[0]
    polys = [p for p in ax.patches if isinstance(p, Polygon) and not hasattr(p, "get_radius")]
    assert len(polys) == 2  # the two boxes
    corners = polys[0].get_xy()[:4]
    assert np.allclose(corners.mean(axis=0), (0.7, 0.7)) and \
        np.linalg.norm(corners[1] - corners[0]) == pytest.approx(0.3)
    texts = [t.get_text() for t in ax.texts]
    assert {"0", "1", "2", "3"} <= set(texts)  # the file's obstacle numbers
    labels = [t.get_text() for t in ax.texts if t.get_text().endswith(" s")]
    # five snapshot times over the 4 s plan; resting ones are merged
    assert labels == ["0.0-1.0 s", "2.0 s", "3.0-4.0 s"]
    legend = [t.get_text() for t in fig.legends[0].get_texts()]
    assert "moving obstacle (darker: later)" in legend
    assert iio.imread(plot.plot_plan(scn, scn.straight_line(), tmp_path / "b.png")).std() > 5
