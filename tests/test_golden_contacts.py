"""Regression on MuJoCo contact counts: the golden set's stored plans, executed again.

A change to the world, the tracker or contact accounting that changes any count, pair or
clearance fails here with one line per difference naming the case and the pair. When the
change is meant, regenerate with ``python scripts/make_golden.py`` (it prints what changed).
"""
import json
import shutil

import numpy as np
import pytest

from pdmsim.constraints import check
from pdmsim.golden import GOLDEN_DIR, compare, execute_case, load_golden
from pdmsim.margins import resolve_margins

CASES, SCENARIOS, PLANS = load_golden()


@pytest.fixture(scope="module")
def executed():
    """The record of every case, simulated once for this module."""
    return {c["id"]: execute_case(SCENARIOS[c["instance"]], PLANS[c["id"]]) for c in CASES}


def test_golden_contacts_unchanged(executed):
    diffs = [line for c in CASES for line in compare(c["id"], c["expected"], executed[c["id"]])]
    assert not diffs, ("MuJoCo execution changed (python scripts/make_golden.py regenerates "
                       "the golden set if this is meant):\n" + "\n".join(diffs))


def test_golden_covers_every_family_and_stored_verdicts_hold():
    families = {SCENARIOS[c["instance"]].family for c in CASES}
    assert families == {"narrow-corridor", "obstacle-dense", "agent-dense", "circle-swap"}
    for c in CASES:
        scn, plan = SCENARIOS[c["instance"]], PLANS[c["id"]]
        assert plan.shape == (scn.n_agents, scn.horizon, 2)
        assert check(scn, plan).feasible == c["feasible"], c["id"]
        assert check(scn, plan, margins=resolve_margins(scn)).feasible == c["feasible_margin"], c["id"]


def test_feasible_plans_make_no_contact_and_straight_lines_do():
    feasible = [c for c in CASES if c["feasible_margin"]]
    assert {c["method"] for c in feasible} >= {"pp", "project", "pdm"}
    for c in feasible:
        assert c["expected"]["contacts"] == 0, c["id"]
    pdm = [c for c in CASES if c["method"] == "pdm"]
    assert len(pdm) == len(SCENARIOS) and all(c["feasible_margin"] for c in pdm)
    for method in ("straight", "dm"):  # positive controls: the counting sees collisions
        controls = [c for c in CASES if c["method"] == method]
        assert len(controls) == len(SCENARIOS), method
        for c in controls:
            assert not c["feasible"] and c["expected"]["contacts"] > 0, c["id"]


def test_an_altered_expectation_fails_naming_instance_and_pair(tmp_path, executed):
    shutil.copytree(GOLDEN_DIR, tmp_path / "golden")
    path = tmp_path / "golden" / "golden.json"
    d = json.loads(path.read_text())
    case = next(c for c in d["cases"] if c["method"] == "straight" and c["instance"].startswith("NC1"))
    dropped = case["expected"]["pairs"].pop(0)
    case["expected"]["contacts"] -= 1
    path.write_text(json.dumps(d))
    cases, _, _ = load_golden(tmp_path / "golden")
    altered = next(c for c in cases if c["id"] == case["id"])
    diffs = compare(altered["id"], altered["expected"], executed[altered["id"]])
    assert any(line.startswith(altered["id"]) and "contact events" in line for line in diffs)
    pair_lines = [line for line in diffs if dropped[0] in line and dropped[1] in line]
    assert len(pair_lines) == 1 and altered["instance"] in pair_lines[0] and "is new" in pair_lines[0]
    # a clearance moved by a micrometre is a change too
    altered["expected"]["min_clearance"]["agent_agent"] += 2e-6
    assert any("min clearance agent_agent" in line
               for line in compare(altered["id"], altered["expected"], executed[altered["id"]]))
    assert compare(altered["id"], executed[altered["id"]], executed[altered["id"]]) == []
    assert np.isfinite(executed[altered["id"]]["min_clearance"]["agent_agent"])
