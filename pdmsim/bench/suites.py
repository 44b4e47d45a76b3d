"""What a benchmark runs on: suite files, and a user's own scenario files or folders of them.

Suite files (format ``pdmsim.suite/1``, written by ``scripts/make_suites.py``): a header
(name, family, counts, base seed, the index of each instance in its seed stream) and
``scenarios``, a list of ``pdmsim.scenario/1`` objects; docs/benchmark.md describes them.
A folder of scenario files is one suite named after the folder (its ``*.json`` files in name
order); scenario files given one by one form one suite named ``scenarios``, in the order given.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from pdmsim.errors import InputError
from pdmsim.fileio import read_json
from pdmsim.scenario import FORMAT as SCENARIO_FORMAT, Scenario

SUITE_FORMAT = "pdmsim.suite/1"
SUITES_DIR = Path(__file__).resolve().parents[2] / "assets" / "suites"
FILES_SUITE = "scenarios"  # the suite of scenario files given one by one
MAX_FOLDER_FILES = 10_000


@dataclass
class Suite:
    """One suite: ``name``, ``path`` (its file or folder), ``header`` (a suite file's keys but
    scenarios; for scenario files, ``files``), ``scenarios``."""

    name: str
    path: Path
    header: dict
    scenarios: list[Scenario]


def suite_text(d: dict) -> str:
    """A suite dict as its file text: one header key per line, then one scenario per line."""
    lines = [f" {json.dumps(k)}: {json.dumps(v)}," for k, v in d.items() if k != "scenarios"]
    scns = ",\n".join("  " + json.dumps(s, separators=(",", ":")) for s in d["scenarios"])
    return "{\n" + "\n".join(lines) + '\n "scenarios": [\n' + scns + "\n ]\n}\n"


def suite_path(arg: str) -> Path:
    """A suite given as a file name, or as a name in assets/suites/ (``NC1`` -> NC1.json)."""
    p = Path(arg)
    if p.suffix == ".json" or p.exists():
        return p
    return SUITES_DIR / f"{arg}.json"


def _unique(path: Path, scenarios: list[Scenario], sources: list[str]) -> None:
    seen: dict[str, str] = {}
    for s, src in zip(scenarios, sources):
        if s.name in seen:
            raise InputError(f"{src}: name: {s.name!r} is also the name of {seen[s.name]}; the "
                             f"instances of suite {path} need distinct names")
        seen[s.name] = src


def load_suite(arg: str) -> Suite:
    """Read and validate a suite file; ``InputError`` names the file and the instance."""
    path = suite_path(arg)
    if not path.exists():
        known = sorted(q.stem for q in SUITES_DIR.glob("*.json"))
        raise InputError(f"{arg}: no such suite file, folder or suite name (known: {', '.join(known)})")
    return _suite_of(path, read_json(path))


def _suite_of(path: Path, d) -> Suite:
    if not isinstance(d, dict) or d.get("format") != SUITE_FORMAT:
        raise InputError(f"{path}: format: expected {SUITE_FORMAT!r} or {SCENARIO_FORMAT!r}")
    scns = d.get("scenarios")
    if not isinstance(scns, list) or not scns:
        raise InputError(f"{path}: scenarios: expected a non-empty list")
    sources = [f"{path} scenario {k}" for k in range(len(scns))]
    scenarios = [Scenario.from_dict(s, source=src) for s, src in zip(scns, sources)]
    names = [s.name for s in scenarios]
    if len(set(names)) != len(names):
        raise InputError(f"{path}: scenarios: instance names are not unique")
    header = {k: v for k, v in d.items() if k != "scenarios"}
    return Suite(str(d.get("name", path.stem)), path, header, scenarios)


def _folder_suite(folder: Path) -> Suite:
    files = sorted(p for p in folder.glob("*.json") if not p.name.startswith("."))
    if not files:
        raise InputError(f"{folder}: holds no scenario files (*.json)")
    if len(files) > MAX_FOLDER_FILES:
        raise InputError(f"{folder}: {len(files)} files, more than the limit {MAX_FOLDER_FILES}")
    scenarios = []
    for f in files:
        d = read_json(f)
        if not (isinstance(d, dict) and d.get("format") == SCENARIO_FORMAT):
            raise InputError(f"{f}: format: expected {SCENARIO_FORMAT!r} (every file in the folder "
                             f"{folder} is read as a scenario)")
        scenarios.append(Scenario.from_dict(d, source=str(f)))
    _unique(folder, scenarios, [str(f) for f in files])
    name = folder.resolve().name or "scenarios"
    return Suite(name, folder, {"files": [str(f) for f in files]}, scenarios)


def load_suites(args: list[str]) -> list[Suite]:
    """The suites named by ``args``: suite files or names, folders of scenario files, and
    scenario files (all of these together one suite, ``FILES_SUITE``, after the others)."""
    suites, files, scns = [], [], []
    for arg in args:
        p = Path(arg)
        if p.is_dir():
            suites.append(_folder_suite(p))
            continue
        path = suite_path(arg)
        if not path.exists():
            load_suite(arg)  # raises, listing the known names
        d = read_json(path)
        if isinstance(d, dict) and d.get("format") == SCENARIO_FORMAT:
            files.append(str(path))
            scns.append(Scenario.from_dict(d, source=str(path)))
        else:
            suites.append(_suite_of(path, d))
    if scns:
        _unique(Path(FILES_SUITE), scns, files)
        suites.append(Suite(FILES_SUITE, Path("."), {"files": files}, scns))
    if len({s.name for s in suites}) != len(suites):
        raise InputError("suites: two suites have the same name")
    return suites
