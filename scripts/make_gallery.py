"""The gallery in docs/gallery/: PDM beside DM on the paper's named instances.

    python scripts/make_gallery.py            # NC1 NC2 OD1 OD2 (assets/scenarios/), seed 0
    python scripts/make_gallery.py --figures-only   # only the two pictures below

Also ``warehouse-straight.png`` and ``crossing-straight.png``: the straight line on
``pdmsim generate warehouse --seed 0`` (boxes) and ``crossing --seed 0`` (moving
cylinders), with the referee's red rings where it collides.

For each instance: ``NAME-pdm.png`` and ``NAME-dm.png`` (``pdmsim plot``'s figure: starts,
goals, paths, red rings where the referee finds a collision, the verdict in the title) and
``NAME.gif``, the two plans executed in MuJoCo side by side (PDM left, DM right; the video
of ``pdmsim simulate --video``: top camera, the clock from 0, the planned path pale under
the motion's trail, a red ring where a contact happens), at 10 frames a second of simulated
time to keep the files small; the shorter run holds its last frame. Prints each file with
its size and each run's contact count.
"""
from __future__ import annotations

import argparse
import itertools
import os
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
os.environ.setdefault("MUJOCO_GL", "egl")

from pdmsim.constraints import check  # noqa: E402
from pdmsim.execute import simulate  # noqa: E402
from pdmsim.plot import plot_plan, verdict_title  # noqa: E402
from pdmsim.playback import execution_frames
from pdmsim.video import write_video  # noqa: E402
from pdmsim.scenario import load_scenario  # noqa: E402
from pdmsim.world import build_world  # noqa: E402
from planners.registry import plan  # noqa: E402

FPS = 10.0
SIZE = 240  # pixels per side of each half of a GIF frame


def run(scn, traj):
    """(frames iterator, execution) of ``traj`` (N, H, 2) executed in MuJoCo."""
    world = build_world(scn)
    every = max(1, int(round(1.0 / (FPS * world.model.opt.timestep))))
    ex = simulate(scn, traj, world=world, record_every=every)
    return execution_frames(world, ex, width=SIZE, height=SIZE, plan=traj), ex


def side_by_side(left, right):
    """Pairs of frames until both runs end; the one that ends first repeats its last frame."""
    last = [None, None]
    for a, b in itertools.zip_longest(left, right):
        last = [a if a is not None else last[0], b if b is not None else last[1]]
        yield last[0], last[1]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("names", nargs="*", default=["NC1", "NC2", "OD1", "OD2"])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "gallery")
    ap.add_argument("--figures-only", action="store_true",
                    help="only the warehouse and crossing pictures (no planning, no video)")
    args = ap.parse_args(argv)
    args.out.mkdir(exist_ok=True)
    for family in ("warehouse", "crossing"):
        from pdmsim.generators import generate

        scn = generate(family, seed=0)
        traj = scn.straight_line()
        png = plot_plan(scn, traj, args.out / f"{family}-straight.png", dpi=100, size_in=5.0,
                        title=verdict_title(scn, "straight", check(scn, traj)))
        print(f"{png}: {png.stat().st_size // 1024} KiB")
    if args.figures_only:
        return 0
    for name in args.names:
        scn = load_scenario(ROOT / "assets" / "scenarios" / f"{name}.json")
        runs = []
        for method in ("pdm", "dm"):
            traj = plan(method, scn, seed=args.seed).trajectories
            png = plot_plan(scn, traj, args.out / f"{name}-{method}.png", dpi=80, size_in=4.0,
                            title=verdict_title(scn, method, check(scn, traj)))
            print(f"{png}: {png.stat().st_size // 1024} KiB")
            runs.append(run(scn, traj))
        (pdm_frames, pdm_ex), (dm_frames, dm_ex) = runs
        gif = write_video((np.concatenate([a, b], axis=1) for a, b in side_by_side(pdm_frames, dm_frames)),
                          args.out / f"{name}.gif", FPS)
        print(f"{gif}: {gif.stat().st_size // 1024} KiB; contact events pdm {pdm_ex.contacts}, "
              f"dm {dm_ex.contacts}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
