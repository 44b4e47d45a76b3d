"""Regenerate the six shipped benchmark instances in assets/scenarios/ from fixed seeds.

    python scripts/make_assets.py [--out assets/scenarios] [--check]

``--check`` writes nothing: it exits 1 if a shipped file differs from what the seeds give.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from pdmsim.generators import generate
from pdmsim.scenario import Scenario, load_scenario, save_scenario

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "assets" / "scenarios"

# name: (family, seed, n_agents, n_obstacles) -- None = the family default
ASSETS = {
    "NC1": ("narrow-corridor", 1, 2, None),
    "NC2": ("narrow-corridor", 2, 4, None),
    "OD1": ("obstacle-dense", 1, 4, 20),
    "OD2": ("obstacle-dense", 2, 4, 20),
    "AS1": ("agent-dense", 1, 16, 4),
    "AS2": ("agent-dense", 2, 24, 4),
}


def build_assets() -> dict[str, Scenario]:
    """The six instances, generated in memory."""
    return {name: generate(fam, seed=seed, n_agents=n, n_obstacles=m, name=name)
            for name, (fam, seed, n, m) in ASSETS.items()}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=OUT)
    ap.add_argument("--check", action="store_true", help="compare with the shipped files, write nothing")
    args = ap.parse_args(argv)
    stale = []
    for name, scn in build_assets().items():
        path = args.out / f"{name}.json"
        if args.check:
            if not path.exists() or load_scenario(path).to_dict() != scn.to_dict():
                stale.append(name)
            continue
        save_scenario(scn, path)
        print(f"{path}: {scn.family}, {scn.n_agents} agents, {scn.n_obstacles} obstacles")
    if stale:
        print(f"stale assets: {', '.join(stale)} (run scripts/make_assets.py)", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
