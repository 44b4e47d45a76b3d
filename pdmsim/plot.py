"""A picture of a plan (like the paper's figures), drawn with matplotlib's Agg canvas.

``plot_plan`` draws the workspace box, obstacles as filled grey discs, and for each agent its
start (dashed circle of its radius, with the agent's number), its goal (solid circle) and its
path (a line), all in the agent's colour: :func:`pdmsim.palette.agent_color`, the same as in
the videos; a legend says which mark is which. ``verdict_title`` makes the title that
``pdmsim plot`` and the demo use: the scenario, the method and the referee's verdict.
No display and no pyplot state: a ``Figure`` is drawn on its own Agg canvas.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .errors import InputError
from .fileio import atomic_path
from .palette import agent_color
from .scenario import Scenario

IMAGE_SUFFIXES = (".png", ".pdf", ".svg")
OBSTACLE_GREY = "0.55"
OBSTACLE_EDGE = "0.35"
LINE_WIDTH = 1.2        # points
GOAL_FILL_ALPHA = 0.25


def plot_plan(scn: Scenario, trajectories: np.ndarray, path: str | Path, *,
              title: str | None = None, dpi: int = 150, size_in: float = 5.0) -> Path:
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
                      size_in=size_in)
    try:
        with atomic_path(path) as tmp:
            fig.savefig(tmp, format=suffix[1:])
    except OSError as err:
        raise InputError(f"{path}: cannot write image: {err.strerror or err}") from None
    return path


def verdict_title(scn: Scenario, method: str, report) -> str:
    """"name - method: feasible" or "... INFEASIBLE (k violations, c continuous collisions)"
    from a :class:`pdmsim.constraints.ConstraintReport` of the plan."""
    if report.feasible:
        verdict = "feasible"
    else:
        verdict = (f"INFEASIBLE ({sum(report.violations.values())} violations, "
                   f"{report.continuous_collisions} continuous collisions)")
    return f"{scn.name} - {method}: {verdict}, path length {report.path_length:.3f} m"


def plan_figure(scn: Scenario, trajectories: np.ndarray, *, title: str | None = None,
                dpi: int = 150, size_in: float = 5.0):
    """A matplotlib ``Figure`` (on an Agg canvas) of ``trajectories`` (N, H, 2) in ``scn``.

    Workspace box; obstacles as filled grey discs; per agent, in its colour, the start as a
    dashed circle of its radius with the agent's number beside it, the goal as a solid
    circle (lightly filled) and the path as a line; a legend of the three marks. Equal
    aspect; the longer side of the workspace spans about ``size_in`` inches.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D
    from matplotlib.patches import Circle, Patch, Rectangle

    traj = _check_trajectories(scn, trajectories, "plot")
    (xmin, ymin), (xmax, ymax) = scn.workspace
    w, h = xmax - xmin, ymax - ymin
    scale = size_in / max(w, h)
    fig = Figure(figsize=(max(w * scale, 2.0) + 1.6, max(h * scale, 2.0) + (0.3 if title else 0.0)),
                 dpi=dpi)  # 1.6 in on the right for the legend
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    ax.add_patch(Rectangle((xmin, ymin), w, h, fill=False, edgecolor="black", linewidth=1.2))
    for c, r in zip(scn.obstacle_centers, scn.obstacle_radii):
        ax.add_patch(Circle(c, r, facecolor=OBSTACLE_GREY, edgecolor=OBSTACLE_EDGE,
                            linewidth=0.6))
    for i in range(scn.n_agents):
        color = agent_color(i)
        r = float(scn.radii[i])
        ax.add_patch(Circle(scn.starts[i], r, fill=False, edgecolor=color, linestyle="--",
                            linewidth=LINE_WIDTH))
        ax.add_patch(Circle(scn.goals[i], r, facecolor=color[:3] + (GOAL_FILL_ALPHA,),
                            edgecolor=color, linewidth=LINE_WIDTH))
        ax.plot(traj[i, :, 0], traj[i, :, 1], color=color, linewidth=LINE_WIDTH,
                solid_capstyle="round")
    label_size = max(4.0, min(8.0, 60.0 / max(scn.n_agents, 1) ** 0.5))
    for i in range(scn.n_agents):
        ax.annotate(str(i), scn.starts[i], xytext=(0, 0), textcoords="offset points",
                    ha="center", va="center", fontsize=label_size, color=agent_color(i),
                    fontweight="bold")
    handles = [Line2D([], [], color="0.3", linestyle="--", marker="o", markersize=0, label="start (agent number)"),
               Patch(facecolor=(0.3, 0.3, 0.3, GOAL_FILL_ALPHA), edgecolor="0.3", label="goal"),
               Line2D([], [], color="0.3", linewidth=LINE_WIDTH, label="path"),
               Patch(facecolor=OBSTACLE_GREY, edgecolor=OBSTACLE_EDGE, label="obstacle")]
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=7,
              frameon=False, borderaxespad=0.0)
    pad = 0.03 * max(w, h)
    ax.set_xlim(xmin - pad, xmax + pad)
    ax.set_ylim(ymin - pad, ymax + pad)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.tick_params(labelsize=7)
    if title:
        ax.set_title(title, fontsize=9)
    fig.tight_layout()
    return fig


def _check_trajectories(scn: Scenario, trajectories, path) -> np.ndarray:
    t = np.asarray(trajectories, dtype=float)
    if t.ndim != 3 or t.shape[0] != scn.n_agents or t.shape[2] != 2 or t.shape[1] < 1:
        raise InputError(f"{path}: trajectories must have shape (N = {scn.n_agents}, H, 2), "
                         f"got {t.shape}")
    bad = ~np.isfinite(t).all(axis=(1, 2))
    if bad.any():
        raise InputError(f"{path}: agent {int(np.flatnonzero(bad)[0])}: trajectory is not finite")
    return t
