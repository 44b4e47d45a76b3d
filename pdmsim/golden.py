"""The golden contact set: stored plans and the MuJoCo contact events they are expected to make.

Files in ``tests/golden/`` (written by ``scripts/make_golden.py``, read by
``tests/test_golden_contacts.py``):

- ``golden.json`` (format ``pdmsim.golden/1``): ``scenarios`` (each instance once, by name)
  and ``cases``, each with ``id`` (``"INSTANCE/METHOD"``), ``instance``, ``suite``, ``index``,
  ``method``, the plan's
  ``feasible`` / ``feasible_margin`` verdicts (``check`` plain and with the tracker's margins),
  and ``expected``: ``contacts``, ``contact_steps``, ``pairs`` (one ``[geom, geom, kind,
  start_s, end_s]`` per contact event), ``min_clearance`` {agent_agent, agent_obstacle} [m] and
  ``goals_reached``;
- ``plans.npz``: the plan (N, H, 2) [m] of each case, keyed by ``array_key(id)``.

``compare(case_id, expected, actual)`` lists every difference as one line that names the case
and, for contact events, the pair (an empty list: unchanged).
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from .errors import InputError
from .fileio import atomic_path, read_json, write_text_atomic
from .scenario import Scenario

FORMAT = "pdmsim.golden/1"
GOLDEN_DIR = Path(__file__).resolve().parents[1] / "tests" / "golden"
CLEARANCE_TOL = 1e-6  # m: a clearance that moves by more than this is a change
TIME_TOL = 1e-9       # s: event times are whole simulation steps


def array_key(case_id: str) -> str:
    return case_id.replace("/", "__")


def expected_from(ex_json: dict) -> dict:
    """The compared part of ``Execution.to_json()``."""
    return {
        "contacts": int(ex_json["contacts"]),
        "contact_steps": int(ex_json["contact_steps"]),
        "pairs": [[p["geoms"][0], p["geoms"][1], p["kind"], p["start_s"], p["end_s"]]
                  for p in ex_json["pairs"]],
        "min_clearance": dict(ex_json["min_clearance"]),
        "goals_reached": int(ex_json["goals_reached"]),
    }


def execute_case(scn: Scenario, plan: np.ndarray) -> dict:
    """Simulate one case's plan (N, H, 2) now; returns the ``expected``-shaped record."""
    from .execute import simulate

    return expected_from(simulate(scn, plan).to_json())


def compare(case_id: str, expected: dict, actual: dict) -> list[str]:
    """Every difference between two ``expected`` records, one line each, naming case and pair."""
    out = []
    if expected["contacts"] != actual["contacts"]:
        out.append(f"{case_id}: {expected['contacts']} contact events expected, now {actual['contacts']}")
    if expected["contact_steps"] != actual["contact_steps"]:
        out.append(f"{case_id}: {expected['contact_steps']} contact steps expected, now {actual['contact_steps']}")

    def events(rec):
        return {(a, b, kind, round(t0 / TIME_TOL)): t1 for a, b, kind, t0, t1 in rec["pairs"]}

    old, new = events(expected), events(actual)
    for key in sorted(old.keys() - new.keys()):
        out.append(f"{case_id}: pair {key[0]} - {key[1]} ({key[2]}) touching at "
                   f"{key[3] * TIME_TOL:.3f} s expected, now absent")
    for key in sorted(new.keys() - old.keys()):
        out.append(f"{case_id}: pair {key[0]} - {key[1]} ({key[2]}) touching at "
                   f"{key[3] * TIME_TOL:.3f} s is new")
    for key in sorted(old.keys() & new.keys()):
        if abs(old[key] - new[key]) > TIME_TOL:
            out.append(f"{case_id}: pair {key[0]} - {key[1]} ({key[2]}) from {key[3] * TIME_TOL:.3f} s "
                       f"separated at {old[key]:.3f} s, now {new[key]:.3f} s")
    for kind, was in expected["min_clearance"].items():
        now = actual["min_clearance"].get(kind)
        if (was is None) != (now is None) or (was is not None and abs(was - now) > CLEARANCE_TOL):
            out.append(f"{case_id}: min clearance {kind} {was} m expected, now {now} m")
    if expected["goals_reached"] != actual["goals_reached"]:
        out.append(f"{case_id}: {expected['goals_reached']} goals reached expected, now {actual['goals_reached']}")
    return out


def load_golden(folder: str | Path = GOLDEN_DIR) -> tuple[list[dict], dict[str, Scenario],
                                                         dict[str, np.ndarray]]:
    """(cases, scenarios by instance name, plans by case id) from ``folder``."""
    folder = Path(folder)
    d = read_json(folder / "golden.json")
    if not isinstance(d, dict) or d.get("format") != FORMAT:
        raise InputError(f"{folder / 'golden.json'}: format: expected {FORMAT!r}")
    scns = {k: Scenario.from_dict(v, source=f"golden scenario {k}") for k, v in d["scenarios"].items()}
    with np.load(folder / "plans.npz", allow_pickle=False) as z:
        plans = {c["id"]: z[array_key(c["id"])].copy() for c in d["cases"]}
    return d["cases"], scns, plans


def save_golden(cases: list[dict], scenarios: dict[str, Scenario], plans: dict[str, np.ndarray],
                folder: str | Path = GOLDEN_DIR) -> None:
    """Write ``golden.json`` and ``plans.npz`` atomically (one scenario or case per line)."""
    folder = Path(folder)
    line = lambda x: json.dumps(x, separators=(",", ":"), allow_nan=False)  # noqa: E731
    scns = ",\n".join(f"  {json.dumps(k)}: {line(s.to_dict())}" for k, s in scenarios.items())
    body = ",\n".join("  " + line(c) for c in cases)
    write_text_atomic(folder / "golden.json", '{\n "format": "%s",\n "scenarios": {\n%s\n },\n'
                      ' "cases": [\n%s\n ]\n}\n' % (FORMAT, scns, body))
    with atomic_path(folder / "plans.npz") as tmp:
        with open(tmp, "wb") as fh:
            np.savez_compressed(fh, **{array_key(c["id"]): plans[c["id"]] for c in cases})
