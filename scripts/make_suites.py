"""Regenerate the fixed benchmark suites in assets/suites/ from their (family, base seed).

    python scripts/make_suites.py [--out assets/suites] [--check] [--only NC1 AS2 ...]

Suite ``S`` holds ``COUNT`` instances; instance k is ``generate(family,
instance_seed(base_seed, j), n_agents, n_obstacles)`` for the k-th index j = 0, 1, ... whose
draw the generator accepts (an index whose seed yields no solvable instance is skipped and the
skip is recorded); coordinates, radii and speeds are rounded to 1e-6 (micrometres) and the
rounded instance is validated again. Base seeds are 900000 and above: training data (``pdmsim dataset``) uses
base seeds in [1000, 900000), so no suite instance comes from a training stream
(docs/benchmark.md states the rule). ``--check`` writes nothing and exits 1 if a shipped
file differs from what the seeds give.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pdmsim.bench.suites import SUITE_FORMAT, suite_text  # noqa: E402
from pdmsim.dataset import instance_seed  # noqa: E402
from pdmsim.errors import InputError  # noqa: E402
from pdmsim.generators import generate  # noqa: E402
from pdmsim.scenario import Scenario  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "assets" / "suites"
COUNT = 20
SUITE_SEED_MIN = 900_000  # training data never uses a base seed at or above this

# name: (family, base seed, n_agents, n_obstacles, what it is) -- None = the family default
SUITES = {
    "NC1": ("narrow-corridor", 900_100, 2, None, "one pair swaps ends of a narrow corridor"),
    "NC2": ("narrow-corridor", 900_200, 4, None, "two pairs swap ends of a narrow corridor"),
    "OD1": ("obstacle-dense", 900_300, 4, 20, "4 agents among 20 random cylinders"),
    "OD2": ("obstacle-dense", 900_400, 4, 20, "4 agents among 20 random cylinders (other draws)"),
    "AS1": ("agent-dense", 900_500, 16, 4, "16 agents, 4 cylinders, 1 m square"),
    "AS2": ("agent-dense", 900_600, 32, 4, "32 agents, 4 cylinders, 1.41 m square"),
    "CS16": ("circle-swap", 900_700, 16, 0, "16 agents swap to the antipodes of a circle"),
    "SCALE64": ("agent-dense", 900_800, 64, 0, "64 agents, no cylinders, 2 m square"),
    "WH1": ("warehouse", 900_900, 6, 8, "6 agents in the aisles between 8 box shelves"),
    "RM1": ("rooms", 901_000, 4, 2, "4 agents move between four rooms through doors in box walls"),
    "CX1": ("crossing", 901_100, 6, 6, "6 agents cross three lanes of 6 moving cylinders"),
}
# Fleet-size suites (16 agents and 6.25 cylinders per square metre, amax on every robot),
# shipped in assets/suites/ but built and checked only when named with --only: every agent
# of a 256-agent draw searches its free path, seconds of CPU per instance.
SCALE_SUITES = {
    "SCALE128": ("agent-dense", 901_200, 128, 50,
                 "128 agents with amax among 50 cylinders, 2.83 m square (SCALE256's densities)"),
    "SCALE256": ("agent-dense", 901_300, 256, 100,
                 "256 agents with amax among 100 cylinders, 4 m square: 16 agents and 6.25 cylinders per m^2"),
}


def build_suite(name: str, count: int = COUNT) -> dict:
    """The suite ``name`` as the dict written to assets/suites/NAME.json."""
    family, base, n, m, what = {**SUITES, **SCALE_SUITES}[name]
    assert base >= SUITE_SEED_MIN
    scenarios, indices, skipped = [], [], []
    j = 0
    while len(scenarios) < count:
        seed = instance_seed(base, j)
        try:
            scn = generate(family, seed=seed, n_agents=n, n_obstacles=m, name=f"{name}-{len(scenarios):02d}")
        except InputError:
            skipped.append(j)
        else:
            # Micrometre coordinates halve the files; the rounded instance is re-validated.
            d = _rounded(scn.to_dict())
            Scenario.from_dict(d, source=f"{name} instance {len(scenarios)}")
            scenarios.append(d)
            indices.append(j)
        j += 1
    return {"format": SUITE_FORMAT, "name": name, "description": what, "family": family,
            "n_agents": n, "n_obstacles": m, "base_seed": base,
            "seed_rule": "instance k: generate(family, instance_seed(base_seed, index[k]), n_agents, n_obstacles)",
            "index": indices, "skipped": skipped, "scenarios": scenarios}


def _rounded(x, digits: int = 6):
    """``x`` (a scenario dict) with every float rounded to ``digits`` decimals [m, s, m/s]."""
    if isinstance(x, float):
        return round(x, digits)
    if isinstance(x, list):
        return [_rounded(v, digits) for v in x]
    if isinstance(x, dict):
        return {k: _rounded(v, digits) for k, v in x.items()}
    return x


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=OUT)
    ap.add_argument("--check", action="store_true", help="compare with the shipped files, write nothing")
    ap.add_argument("--only", nargs="*", default=None, choices=[*SUITES, *SCALE_SUITES],
                    help="suite names (default: all shipped ones; SCALE128 and SCALE256 only when named)")
    args = ap.parse_args(argv)
    stale = []
    for name in args.only or SUITES:
        text = suite_text(build_suite(name))
        path = args.out / f"{name}.json"
        if args.check:
            if not path.exists() or path.read_text() != text:
                stale.append(name)
            continue
        from pdmsim.fileio import write_text_atomic

        write_text_atomic(path, text)
        d = json.loads(text)
        print(f"{path}: {d['family']}, {d['n_agents']} agents, {len(d['scenarios'])} instances, "
              f"base seed {d['base_seed']}, skipped indices {d['skipped']}, {len(text) // 1024} KiB")
    if stale:
        print(f"stale suites: {', '.join(stale)} (run scripts/make_suites.py)", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
