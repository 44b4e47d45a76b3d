"""A picture of a plan, drawn with matplotlib's Agg canvas (no display, no pyplot state).

What :func:`plan_figure` draws, and why each mark looks the way it does:

- the workspace as a black box; each obstacle in grey with its index in white, the same
  index ``check`` ("agent 0 hits obstacle 6") and ``simulate`` ("agent_0-obstacle_6")
  print: a static cylinder as a disc, a box as its rotated rectangle, a moving cylinder as
  faded snapshots along its dashed path at evenly spaced times (darker: later), labelled with
  their times where the labels do not overlap (the robots' paths carry small ticks at the
  same times, so who is where when can be read off);
- per agent, in its colour (:func:`pdmsim.palette.agent_color`, the same as in the videos):
  the start as a hollow circle of the agent's radius with its number inside, the goal as a
  filled disc with a cross, and the path as a line with a thin white casing, so crossing
  paths stay apart; numbers are drawn last, cased in white, so no disc hides them;
- where the referee finds a problem (:func:`pdmsim.plot_marks.violation_marks`): a red ring
  around each collision at its deepest point, a red triangle at each agent's worst
  waypoint for a broken speed, acceleration, wall or endpoint constraint;
- a legend under the axes and the title above them, both inside the figure (constrained
  layout; a long title is wrapped, never cut).

``verdict_title`` makes the title that ``pdmsim plot`` and the demo use: the scenario, the
method and the referee's verdict.
"""
from __future__ import annotations

import textwrap
from pathlib import Path

import numpy as np

from .errors import InputError
from .fileio import atomic_path
from .palette import agent_color
from .plot_marks import violation_marks
from .scenario import Scenario

IMAGE_SUFFIXES = (".png", ".pdf", ".svg")
OBSTACLE_GREY = "0.55"
OBSTACLE_EDGE = "0.3"
LINE_WIDTH = 1.6        # points: paths
EDGE_WIDTH = 1.4        # points: start circles, goal discs
GOAL_FILL_ALPHA = 0.35
PATH_ALPHA = 0.9
MARK_RED = (0.86, 0.0, 0.0)
MAX_MARKS = 200         # rings drawn at most (the deepest first); the title has the counts


def plot_plan(scn: Scenario, trajectories: np.ndarray, path: str | Path, *,
              title: str | None = None, dpi: int = 150, size_in: float = 5.0,
              marks: bool = True) -> Path:
    """Draw ``trajectories`` (N, H, 2) [m] of ``scn`` into ``path`` (.png, or .pdf / .svg).

    See :func:`plan_figure` for what is drawn. Written atomically; returns ``path``. Bad
    shapes, non-finite positions or an unsupported suffix raise :class:`InputError`, and no
    file is left behind.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in IMAGE_SUFFIXES:
        raise InputError(f"{path}: unsupported image format {path.suffix or '(no suffix)'!r}; "
                         "use .png, .pdf or .svg")
    fig = plan_figure(scn, _check_trajectories(scn, trajectories, path), title=title, dpi=dpi,
                      size_in=size_in, marks=marks)
    try:
        with atomic_path(path) as tmp:
            fig.savefig(tmp, format=suffix[1:])
    except OSError as err:
        raise InputError(f"{path}: cannot write image: {err.strerror or err}") from None
    return path


def verdict_title(scn: Scenario, method: str, report) -> str:
    """"name - method: feasible, ..." or "... INFEASIBLE (k violations, c continuous
    collisions)" from a :class:`pdmsim.constraints.ConstraintReport` of the plan."""
    if report.feasible:
        verdict = "feasible"
    else:
        verdict = (f"INFEASIBLE ({sum(report.violations.values())} violations, "
                   f"{report.continuous_collisions} continuous collisions)")
    return f"{scn.name} - {method}: {verdict}, path length {report.path_length:.3f} m"


def plan_figure(scn: Scenario, trajectories: np.ndarray, *, title: str | None = None,
                dpi: int = 150, size_in: float = 5.0, marks: bool = True):
    """A matplotlib ``Figure`` (on an Agg canvas) of ``trajectories`` (N, H, 2) in ``scn``.

    What is drawn: the module docstring. Equal aspect; the longer side of the workspace
    spans about ``size_in`` inches; ``marks=False`` leaves out the referee's red marks.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    traj = _check_trajectories(scn, trajectories, "plot")
    (xmin, ymin), (xmax, ymax) = scn.workspace
    w, h = xmax - xmin, ymax - ymin
    scale = size_in / max(w, h)  # inches per metre
    fig_w = max(w * scale, 3.2) + 0.7
    fig = Figure(figsize=(fig_w, max(h * scale, 2.0) + 1.1), dpi=dpi, layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    pt_per_m = scale * 72.0
    found = violation_marks(scn, traj) if marks and traj.shape[1] == scn.horizon else []
    _draw_world(ax, scn, pt_per_m)
    _draw_agents(ax, scn, traj)
    _draw_marks(ax, found)
    _legend(fig, bool(found), scn.n_movers > 0)
    pad = 0.03 * max(w, h)
    ax.set_xlim(xmin - pad, xmax + pad)
    ax.set_ylim(ymin - pad, ymax + pad)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]", fontsize=8)
    ax.set_ylabel("y [m]", fontsize=8)
    ax.tick_params(labelsize=7)
    if title:
        per_line = max(20, int(fig_w * 72 / (9 * 0.55)))  # characters of 9 pt text per line
        fig.suptitle("\n".join(textwrap.wrap(title, per_line)), fontsize=9)
    # The layout once, here, before saving: saving would otherwise draw every mark twice (a
    # pass that only lays out, then the real one); none of the marks takes part in the layout.
    fig.get_layout_engine().execute(fig)
    fig.set_layout_engine(None)
    return fig


# ---------------------------------------------------------------------------- parts

def _add(ax, patch) -> None:
    """Add ``patch`` (or a collection) to ``ax`` as ``add_patch`` draws it, without growing
    the data limits (they are set to the workspace) and outside the layout (:func:`_inside`)."""
    ax.add_artist(_inside(patch))


def _inside(artist):
    """``artist`` (or each of a list), left out of the constrained layout: everything drawn
    inside the workspace, so the layout need not measure hundreds of marks and numbers."""
    for a in artist if isinstance(artist, list) else [artist]:
        a.set_in_layout(False)
    return artist


def _casing(width: float, color="white"):
    from matplotlib import patheffects

    return [patheffects.withStroke(linewidth=width, foreground=color)]


def _draw_world(ax, scn: Scenario, pt_per_m: float) -> None:
    """Workspace box and numbered obstacles: cylinders, boxes, moving cylinders."""
    from matplotlib.patches import Circle, Polygon, Rectangle

    from .geometry import box_corners

    (xmin, ymin), (xmax, ymax) = scn.workspace
    _add(ax, Rectangle((xmin, ymin), xmax - xmin, ymax - ymin, fill=False,
                           edgecolor="black", linewidth=1.2, zorder=1))
    for k, c, r in zip(scn.cylinder_ids, scn.obstacle_centers, scn.obstacle_radii):
        _add(ax, Circle(c, r, facecolor=OBSTACLE_GREY, edgecolor=OBSTACLE_EDGE,
                            linewidth=0.6, zorder=2))
        _obstacle_number(ax, c, k, r, pt_per_m)
    for k, corners, b in zip(scn.box_ids, box_corners(scn.boxes), scn.boxes):
        _add(ax, Polygon(corners, closed=True, facecolor=OBSTACLE_GREY,
                             edgecolor=OBSTACLE_EDGE, linewidth=0.6, zorder=2))
        _obstacle_number(ax, b[:2], k, 0.5 * np.sqrt(b[2] * b[3]), pt_per_m)  # sized by area
    times = snapshot_times(scn)
    placed: list = []  # (x, y, r) of the time labels drawn so far: none is drawn over another
    for k, r, path, c in zip(scn.mover_ids, scn.mover_radii, scn.mover_paths,
                             np.swapaxes(scn.mover_centers(times), 0, 1)):
        line = np.vstack([c[:1], path[:, 1:], c[-1:]])
        _inside(ax.plot(line[:, 0], line[:, 1], color=OBSTACLE_EDGE, linestyle="--",
                        linewidth=0.9, zorder=2))
        for q, (label, xy) in enumerate(_snapshots(times, c)):
            alpha = 0.25 + 0.6 * q / max(len(times) - 1, 1)
            _add(ax, Circle(xy, r, facecolor=(0.45, 0.45, 0.45, alpha),
                                edgecolor=OBSTACLE_EDGE, linewidth=0.6, zorder=2))
            if any(abs(xy[0] - x) < 1.6 * max(r, rr) and abs(xy[1] - y) < 1.2 * max(r, rr)
                   for x, y, rr in placed):
                continue  # the fade still orders it: darker is later
            placed.append((xy[0], xy[1], r))
            ax.annotate(label, xy, xytext=(0, -r * pt_per_m - 2), textcoords="offset points",
                        ha="center", va="top", fontsize=5.5, color="0.25", zorder=8.5)
        _obstacle_number(ax, c[0], k, r, pt_per_m)


def _snapshots(times: np.ndarray, centres: np.ndarray) -> list:
    """(label, centre) per distinct position of a mover at ``times``: "1.0 s", or "0.0-1.0 s"
    where it rests over several snapshot times."""
    out = []
    for t, xy in zip(times, centres):
        if out and np.allclose(out[-1][2], xy, atol=1e-9):
            out[-1][1] = t
        else:
            out.append([t, t, xy])
    return [(f"{a:.1f} s" if a == b else f"{a:.1f}-{b:.1f} s", xy) for a, b, xy in out]


def snapshot_times(scn: Scenario, count: int = 5) -> np.ndarray:
    """(count,) [s]: evenly spaced times over the plan, 0 to (H - 1) dt, where moving
    cylinders are drawn (and the robots' paths ticked); empty without movers."""
    if not scn.n_movers:
        return np.zeros(0)
    return np.linspace(0.0, (scn.horizon - 1) * scn.dt, count)


def _obstacle_number(ax, xy, k, size_m: float, pt_per_m: float) -> None:
    size = float(np.clip(0.9 * size_m * pt_per_m, 4.0, 8.0))
    _inside(ax.text(xy[0], xy[1], str(int(k)), ha="center", va="center", fontsize=size,
                    color="white", fontweight="bold", zorder=8.5, path_effects=_casing(1.6, "0.2")))


def _draw_agents(ax, scn: Scenario, traj: np.ndarray) -> None:
    """Per agent: path (cased), start (hollow, numbered), goal (filled, crossed)."""
    from matplotlib.collections import LineCollection
    from matplotlib.patches import Circle

    n = scn.n_agents
    crosses, cross_colors = [], []
    for i in range(n):
        color = agent_color(i)
        r = float(scn.radii[i])
        _inside(ax.plot(traj[i, :, 0], traj[i, :, 1], color=color, alpha=PATH_ALPHA,
                        linewidth=LINE_WIDTH, solid_capstyle="round", solid_joinstyle="round",
                        zorder=4, path_effects=_casing(LINE_WIDTH + 1.6)))
        _add(ax, Circle(scn.goals[i], r, facecolor=color[:3] + (GOAL_FILL_ALPHA,),
                        edgecolor=color, linewidth=EDGE_WIDTH, zorder=5))
        g, d = scn.goals[i], 0.55 * r
        crosses += [[(g[0] - d, g[1] - d), (g[0] + d, g[1] + d)],
                    [(g[0] - d, g[1] + d), (g[0] + d, g[1] - d)]]
        cross_colors += [color, color]
        _add(ax, Circle(scn.starts[i], r, fill=False, edgecolor=color,
                        linewidth=EDGE_WIDTH + 0.4, zorder=6))
    # every goal's cross in one artist: over its own disc (goal discs do not overlap)
    _add(ax, LineCollection(crosses, colors=cross_colors, linewidths=EDGE_WIDTH, zorder=5,
                            capstyle="butt"))
    times = snapshot_times(scn)
    if len(times) and traj.shape[1] == scn.horizon:
        k = np.clip(times / scn.dt, 0, scn.horizon - 1)
        lo = np.minimum(np.floor(k).astype(int), scn.horizon - 2)
        w = (k - lo)[:, None]
        for i in range(n):
            at = traj[i, lo] * (1 - w) + traj[i, lo + 1] * w
            ax.scatter(at[:, 0], at[:, 1], s=9, marker="o", facecolor="white",
                       edgecolor=agent_color(i), linewidth=1.0, zorder=7)
    label_size = max(4.5, min(8.0, 60.0 / max(n, 1) ** 0.5))
    for i in range(n):  # last: above every disc and path
        _inside(ax.text(scn.starts[i][0], scn.starts[i][1], str(i), ha="center", va="center",
                        fontsize=label_size, color=agent_color(i), fontweight="bold", zorder=9,
                        path_effects=_casing(2.2)))


def _draw_marks(ax, found) -> None:
    """Red rings at collisions, red triangles at an agent's worst broken limit."""
    from matplotlib.patches import Circle

    rings = [m for m in found if m.kind in ("agent_agent", "agent_obstacle")][:MAX_MARKS]
    for m in rings:
        _add(ax, Circle(m.xy, 1.45 * m.radius, fill=False, edgecolor=MARK_RED,
                            linewidth=1.8, zorder=8, path_effects=_casing(3.4)))
    limits = [m for m in found if m.kind not in ("agent_agent", "agent_obstacle")][:MAX_MARKS]
    if limits:
        xy = np.array([m.xy for m in limits])
        ax.scatter(xy[:, 0], xy[:, 1], marker="^", s=40, facecolor="none",
                   edgecolor=MARK_RED, linewidth=1.5, zorder=8)


def _legend(fig, with_marks: bool, with_movers: bool = False) -> None:
    from matplotlib.lines import Line2D

    grey = "0.25"
    handles = [
        Line2D([], [], linestyle="none", marker="o", markersize=9, markerfacecolor="none",
               markeredgecolor=grey, markeredgewidth=1.6, label="start (agent no.)"),
        (Line2D([], [], linestyle="none", marker="o", markersize=9,
                markerfacecolor=(0.25, 0.25, 0.25, GOAL_FILL_ALPHA), markeredgecolor=grey),
         Line2D([], [], linestyle="none", marker="x", markersize=5, markeredgecolor=grey,
                markeredgewidth=1.4)),
        Line2D([], [], color=grey, linewidth=LINE_WIDTH, label="path"),
        Line2D([], [], linestyle="none", marker="o", markersize=9,
               markerfacecolor=OBSTACLE_GREY, markeredgecolor=OBSTACLE_EDGE,
               label="obstacle (no.)"),
    ]
    if with_marks:
        handles += [
            Line2D([], [], linestyle="none", marker="o", markersize=11, markerfacecolor="none",
                   markeredgecolor=MARK_RED, markeredgewidth=1.8, label="collision (check)"),
            Line2D([], [], linestyle="none", marker="^", markersize=7, markerfacecolor="none",
                   markeredgecolor=MARK_RED, markeredgewidth=1.5, label="limit broken (check)"),
        ]
    labels = ["start (agent no.)", "goal", "path", "obstacle (no.)"]
    labels += ["collision (check)", "limit broken (check)"] if with_marks else []
    if with_movers:
        handles += [
            Line2D([], [], linestyle="--", color=OBSTACLE_EDGE, marker="o", markersize=8,
                   markerfacecolor=(0.45, 0.45, 0.45, 0.5), markeredgecolor=OBSTACLE_EDGE),
            Line2D([], [], linestyle="none", marker="o", markersize=4, markerfacecolor="white",
                   markeredgecolor=grey),
        ]
        labels += ["moving obstacle (darker: later)", "robot at those times"]
    fig.legend(handles=handles, labels=labels, loc="outside lower center", ncols=3, fontsize=7,
               frameon=False, handletextpad=0.4, columnspacing=1.2)


def _check_trajectories(scn: Scenario, trajectories, path) -> np.ndarray:
    t = np.asarray(trajectories, dtype=float)
    if t.ndim != 3 or t.shape[0] != scn.n_agents or t.shape[2] != 2 or t.shape[1] < 1:
        raise InputError(f"{path}: trajectories must have shape (N = {scn.n_agents}, H, 2), "
                         f"got {t.shape}")
    bad = ~np.isfinite(t).all(axis=(1, 2))
    if bad.any():
        raise InputError(f"{path}: agent {int(np.flatnonzero(bad)[0])}: trajectory is not finite")
    return t
