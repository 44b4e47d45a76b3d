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
    assert near(img[to_pixel(fig, img, 0.5, 0.85)], grey)  # obstacle centre: filled grey
    for i in range(2):
        color = plot.agent_color(i)
        mid = traj[i, scn.horizon // 2]
        assert near(img[to_pixel(fig, img, *mid)], color, tol=60), (i, mid)  # on the path
        assert not near(img[to_pixel(fig, img, mid[0], 0.5)], color, tol=60)  # off it
    # goal: a lightly filled disc, its edge in the agent's colour (agent 0's goal is at 0.9, 0.5)
    inside = img[to_pixel(fig, img, 0.9, 0.5 + 0.02)][:3].astype(int)
    assert inside.min() > 150 and inside.max() < 255
    # the workspace corner is on the black box line
    assert img[to_pixel(fig, img, 0.0, 0.0)][:3].max() < 80
    assert sorted(p.name for p in tmp_path.iterdir()) == ["plan.png"]


def test_paths_change_the_picture(scn, tmp_path):
    a = iio.imread(plot.plot_plan(scn, bent(scn), tmp_path / "a.png"))
    b = iio.imread(plot.plot_plan(scn, scn.straight_line(), tmp_path / "b.png"))
    assert a.shape == b.shape and np.abs(a.astype(int) - b.astype(int)).sum() > 0


def test_many_agents_get_distinct_colors():
    colors = np.array([plot.agent_color(i)[:3] for i in range(30)])
    d = np.linalg.norm(colors[:, None] - colors[None], axis=2)
    assert d[np.triu_indices(30, 1)].min() > 0.01
    assert np.all((0 <= colors) & (colors <= 1))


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
