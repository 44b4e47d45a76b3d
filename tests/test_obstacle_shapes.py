"""The referee against boxes and moving cylinders: planted cases, and a property test
against an independent computation (shapely for boxes, dense time sampling for movers)."""
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pdmsim.constraints import TOL, check, continuous_penetrations, violation_amounts, worst_violation
from pdmsim.geometry import box_corners, box_signed_distance, segment_rect_min_sd
from pdmsim.scenario import Scenario


def raw(P, radii, vmax=100.0, boxes=(), movers=(), cylinders=(), dt=0.1, ws=((-5.0, -5.0), (5.0, 5.0))):
    """A Scenario built in code (no validation): plan P (N, H, 2) starts and ends it."""
    P = np.asarray(P, float)
    n, H, _ = P.shape
    cyl = np.array(cylinders, float).reshape(-1, 3)
    return Scenario(name="t", family="test", workspace=np.array(ws, float), horizon=H, dt=dt,
                    starts=P[:, 0].copy(), goals=P[:, -1].copy(), radii=np.broadcast_to(radii, (n,)).astype(float),
                    vmax=np.full(n, vmax), obstacle_centers=cyl[:, :2], obstacle_radii=cyl[:, 2],
                    boxes=np.array(boxes, float).reshape(-1, 5),
                    mover_radii=np.array([m[0] for m in movers], float),
                    mover_paths=tuple(np.array(m[1], float) for m in movers))


# ------------------------------------------------------------------ planted cases


@pytest.mark.parametrize("angle", [0.0, 0.7])
def test_a_corner_graze_between_waypoints_is_caught(angle):
    """A disc passes a box's corner diagonally: both waypoints are far away, the closest
    approach is to the corner, 1 mm inside the radius (caught) or 1 mm outside (clear)."""
    r = 0.05
    box = [0.0, 0.0, 0.4, 0.2, angle]
    corner = box_corners(np.array([box]))[0, 2]          # (+w/2, +h/2) in the box's frame
    c, s = np.cos(angle), np.sin(angle)
    out = np.array([[c, -s], [s, c]]) @ (np.array([1.0, 1.0]) / np.sqrt(2))  # away from the box
    along = np.array([-out[1], out[0]])
    for gap, hit in ((r - 1e-3, True), (r + 1e-3, False)):
        mid = corner + gap * out
        P = np.array([[mid - 0.5 * along, mid + 0.5 * along]])
        s_ = raw(P, r, boxes=[box])
        rep = check(s_, P)
        assert rep.violations["agent_obstacle"] == 0         # the waypoints are clear
        assert rep.constraints["agent_obstacle"] == 2
        assert rep.continuous_collisions == int(hit) and rep.feasible == (not hit)
        assert worst_violation(s_, P) == pytest.approx(max(r - gap, 0.0), abs=1e-12)
        if hit:
            assert "agent 0 hits obstacle 0 in continuous time" in rep.details[0]


def test_a_segment_tunnelling_through_a_thin_wall_is_caught():
    """One step jumps a 1 cm wall: both waypoints are 10 cm clear, the segment crosses it."""
    r, t = 0.03, 0.01
    wall = [0.5, 0.5, t, 0.8, 0.0]
    P = np.array([[[0.5 - r - 0.1, 0.5], [0.5 + r + 0.1, 0.5]]])
    s = raw(P, r, boxes=[wall])
    rep = check(s, P)
    assert rep.violations["agent_obstacle"] == 0 and rep.continuous_collisions == 1 and not rep.feasible
    # the deepest point of the crossing is the wall's middle: r + t / 2 inside
    assert worst_violation(s, P) == pytest.approx(r + t / 2, abs=1e-12)
    P2 = P.copy()
    P2[0, :, 1] = 0.5 + 0.4 + r + 1e-3      # above the wall's end: clear
    assert check(raw(P2, r, boxes=[wall]), P2).feasible


def test_a_box_at_a_waypoint_counts_like_a_cylinder():
    r = 0.05
    P = np.array([[[0.0, 0.0], [0.12, 0.0], [0.24, 0.0]], [[0.0, 1.0], [0.12, 1.0], [0.24, 1.0]]])
    s = raw(P, r, boxes=[[0.12, -0.1, 0.3, 0.12, 0.0]], cylinders=[[0.12, 1.06, 0.02]])
    rep = check(s, P)
    # box top at y = -0.04: all three waypoints of agent 0 are 0.04 from it (< r); agent 1's
    # waypoint 1 is 0.06 from the cylinder (< r + 0.02), its others 0.134
    assert rep.violations["agent_obstacle"] == 3 + 1
    assert rep.constraints["agent_obstacle"] == 2 * 3 * 2
    assert any("agent 0 overlaps obstacle 1 by 0.01 m" in d for d in rep.details)


def test_a_mover_sweeping_through_a_waiting_robot_between_waypoints_is_caught():
    """The robot waits at (0.5, 0.5); a cylinder rests left of it at waypoints 3 and
    right of it at waypoint 4, crossing it between them: only the split pieces see it."""
    r, rho = 0.05, 0.05
    H = 8
    P = np.tile([[[0.5, 0.5]]], (1, H, 1))
    mover = (rho, [[0.31, 0.3, 0.5], [0.39, 0.7, 0.5]])
    s = raw(P, r, movers=[mover])
    rep = check(s, P)
    assert rep.violations["agent_obstacle"] == 0      # 0.2 m apart at every waypoint
    assert rep.continuous_collisions == 1 and not rep.feasible
    assert worst_violation(s, P) == pytest.approx(r + rho, abs=1e-12)   # dead centre at t = 0.35 s
    # a mover that passes 2 mm wider is clear
    far = (rho, [[0.31, 0.3, 0.5 + r + rho + 2e-3], [0.39, 0.7, 0.5 + r + rho + 2e-3]])
    assert check(raw(P, r, movers=[far]), P).feasible
    # out and back between two waypoints: at waypoints 3 and 4 it is at the same place,
    # 0.2 m away, so without splitting the segment at its path times nothing would move
    poke = (rho, [[0.3, 0.3, 0.5], [0.35, 0.5, 0.5], [0.4, 0.3, 0.5]])
    rep = check(raw(P, r, movers=[poke]), P)
    assert rep.violations["agent_obstacle"] == 0 and rep.continuous_collisions == 1
    assert worst_violation(raw(P, r, movers=[poke]), P) == pytest.approx(r + rho, abs=1e-12)


def test_a_mover_is_where_its_path_says_at_each_waypoint():
    r, rho = 0.05, 0.05
    P = np.array([[[0.0, 0.0], [0.1, 0.0], [0.2, 0.0]]])
    # at rest at (0.3, 0) until t = 0.1, then moving to (0.1, 0) at t = 0.2: it meets the agent at waypoint 1
    mover = (rho, [[0.1, 0.3, 0.0], [0.2, 0.1, 0.0]])
    s = raw(P, r, movers=[mover])
    dense = violation_amounts(s, P)["agent_obstacle"][0, :, 0]
    np.testing.assert_allclose(dense, [0.1 - 0.3, 0.1 - 0.2, 0.1 - 0.1], atol=1e-12)
    rep = check(s, P)
    assert rep.violations["agent_obstacle"] == 0    # waypoint 2 touches exactly: within the tolerance
    assert rep.continuous_collisions == 1           # between waypoints 1 and 2 they pass through each other


def test_obstacle_numbering_follows_the_file():
    """Messages name obstacles by their index in the file, whatever their kind."""
    from conftest import scenario_dict

    d = scenario_dict(obstacles=[
        {"shape": "box", "center": [0.5, 0.1], "size": [0.2, 0.05]},
        {"center": [0.5, 0.3], "radius": 0.01, "path": [[0.0, 0.5, 0.3], [2.0, 0.5, 0.32]]},
        {"center": [0.5, 0.5], "radius": 0.05},
    ])
    s = Scenario.from_dict(d)
    assert s.cylinder_ids.tolist() == [2] and s.box_ids.tolist() == [0] and s.mover_ids.tolist() == [1]
    rep = check(s, s.straight_line())
    hit = {line.split("obstacle ")[1].split()[0] for line in rep.details if "obstacle" in line}
    assert hit == {"2"}
    assert Scenario.from_dict(s.to_dict()).to_dict() == s.to_dict()


# ------------------------------------------------------------------ property tests

coord = st.floats(-1.0, 1.0, allow_nan=False)
size = st.floats(0.005, 0.8, allow_nan=False)
SETTINGS = dict(max_examples=1000, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.too_slow])


def _shapely_min_sd(p0, p1, box):
    """Least signed distance from segment p0 -> p1 to the box, independently: shapely's
    exact distance outside; inside, shapely's depth at 4001 points (<= 1e-4 of the length off)."""
    import shapely
    from shapely.geometry import LineString, Point, Polygon

    poly = Polygon(box_corners(np.array([box]))[0])
    seg = LineString([p0, p1]) if np.any(p0 != p1) else Point(p0)
    d = seg.distance(poly)
    if d > 0:
        return d, 0.0
    u = np.linspace(0, 1, 4001)[:, None]
    pts = p0 + u * (p1 - p0)
    inside = shapely.contains_xy(poly, pts[:, 0], pts[:, 1])
    depth = shapely.distance(poly.exterior, shapely.points(pts[inside])).max() if inside.any() else 0.0
    return -depth, np.linalg.norm(p1 - p0) / 4000


@settings(**SETTINGS)
@given(x0=coord, y0=coord, x1=coord, y1=coord, cx=coord, cy=coord, w=size, h=size,
       angle=st.floats(-4.0, 4.0), r=st.floats(0.001, 0.3))
def test_box_referee_agrees_with_shapely(x0, y0, x1, y1, cx, cy, w, h, angle, r):
    box = [cx, cy, w, h, angle]
    p0, p1 = np.array([x0, y0]), np.array([x1, y1])
    expect, err = _shapely_min_sd(p0, p1, box)
    got = float(segment_rect_min_sd(*(np.einsum("k,kl->l", p - box[:2], _rot(angle)) for p in (p0, p1)),
                                    np.array([w / 2, h / 2])))
    assert expect - err - 1e-9 <= got <= expect + 1e-9
    P = np.array([[p0, p1]])
    s = raw(P, r, boxes=[box])
    worst = worst_violation(s, P)
    assert worst == pytest.approx(max(r - got, 0.0), abs=1e-12)
    if abs((r - expect) - TOL) > err + 1e-8:   # away from the tolerance's edge
        assert check(s, P).feasible == (r - expect <= TOL)
    # waypoints: the signed distance at each end
    for p in (p0, p1):
        sd = float(box_signed_distance(p, np.array([box]))[0])
        from shapely.geometry import Point, Polygon
        poly = Polygon(box_corners(np.array([box]))[0])
        ref = poly.exterior.distance(Point(p)) * (-1 if poly.contains(Point(p)) else 1)
        assert sd == pytest.approx(ref, abs=1e-9)


def _rot(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s], [s, c]])


# a mover's path times [s] at least 0.01 s apart: times closer than that would make its speed,
# and with it the sampling tolerance below, unbounded (the check would then assert nothing)
times = st.lists(st.integers(0, 120), min_size=1, max_size=5, unique=True).map(lambda ks: [k / 100 for k in ks])


@settings(**SETTINGS)
@given(data=st.data(), ts=times, H=st.integers(2, 6), r=st.floats(0.01, 0.2), rho=st.floats(0.01, 0.2))
def test_mover_referee_agrees_with_dense_time_sampling(data, ts, H, r, rho):
    """check's exact minimum over the pieces against the distance sampled at 20001 times
    (plus the waypoint and path times), which can be at most vmax_rel * step / 2 above it."""
    dt = 0.2
    ts = sorted(ts)
    path = np.array([[t, data.draw(coord), data.draw(coord)] for t in ts])
    P = np.array([[[data.draw(coord), data.draw(coord)] for _ in range(H)]])
    s = raw(P, r, movers=[(rho, path)], dt=dt)
    T = (H - 1) * dt
    tt = np.unique(np.concatenate([np.linspace(0, T, 20001), np.arange(H) * dt, path[:, 0][path[:, 0] <= T]]))
    ax = np.interp(tt, np.arange(H) * dt, P[0, :, 0])
    ay = np.interp(tt, np.arange(H) * dt, P[0, :, 1])
    mx, my = np.interp(tt, path[:, 0], path[:, 1]), np.interp(tt, path[:, 0], path[:, 2])
    dist = np.hypot(ax - mx, ay - my)
    vrel = np.linalg.norm(np.diff(P[0], axis=0), axis=1).max() / dt + (
        np.linalg.norm(np.diff(path[:, 1:], axis=0), axis=1) / np.diff(path[:, 0])).max(initial=0.0)
    err = vrel * (T / 20000) / 2 + 1e-12
    expect = r + rho - dist.min()               # the sampled worst amount (<= the exact one)
    worst = worst_violation(s, P)
    assert max(expect, 0.0) - 1e-12 <= worst <= max(expect + err, 0.0) + 1e-12
    _, ao = continuous_penetrations(s, P)
    assert expect - 1e-12 <= ao[0, 0] <= expect + err
    if abs(expect - TOL) > err + 1e-9:
        assert check(s, P).feasible == (expect <= TOL)
