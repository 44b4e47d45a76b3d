"""What a newcomer meets first: every --help ends with examples that parse as written, a
usage or generator error names the command and the option the user typed, and a success
says what was written where."""
import argparse
import json
import os
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import scenario_dict
from pdmsim.cli import build_parser
from pdmsim.commands import COMMANDS

ROOT = Path(__file__).resolve().parents[1]


def pdmsim(*argv, cwd):
    """``pdmsim argv`` through the entry point, in its own process: (exit status, stdout, stderr)."""
    p = subprocess.run([sys.executable, "-m", "pdmsim", *map(str, argv)], capture_output=True,
                       text=True, cwd=cwd, env={**os.environ, "PYTHONPATH": str(ROOT)})
    return p.returncode, p.stdout, p.stderr


def refused(code, out, err, *needles):
    """Exit 2, nothing on stdout, one line on stderr holding every needle, no traceback."""
    lines = err.strip().splitlines()
    assert code == 2 and out == "" and len(lines) == 1, (code, out, err)
    assert "Traceback" not in err and all(n in lines[0] for n in needles), err


def _subparsers():
    parser = build_parser()
    return next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction)).choices


@pytest.mark.parametrize("name", list(COMMANDS))
def test_every_help_ends_with_examples_that_parse_as_written(name):
    help_text = _subparsers()[name].format_help()
    assert "DESIGN" not in help_text
    examples = help_text.split("\nexamples:\n", 1)[1].strip().splitlines()
    assert examples, help_text
    for line in examples:
        words = shlex.split(line, comments=True)
        assert words[0] == "pdmsim" and words[1] in COMMANDS, line
        # each line is a whole valid command: the parser of its own subcommand accepts it
        build_parser(words[1]).parse_args(words[1:])
    assert any(shlex.split(line, comments=True)[1] == name for line in examples)


def test_a_usage_error_says_error_and_names_the_option(tmp_path):
    (tmp_path / "s.json").write_text(json.dumps(scenario_dict()))
    refused(*pdmsim("plan", "s.json", "--method", "nonsense", "-o", "p.json", cwd=tmp_path),
            "pdmsim plan: error: argument --method: invalid choice: 'nonsense'")
    refused(*pdmsim("check", "s.json", cwd=tmp_path), "pdmsim check: error:", "PLAN")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.json"]


@pytest.mark.parametrize("argv,needles", [
    (["generate", "obstacle-dense", "--agents", "0", "-o", "s.json"], ["error: --agents: ", "1 and 16"]),
    (["generate", "circle-swap", "--obstacles", "99", "-o", "s.json"], ["error: --obstacles: "]),
    (["generate", "narrow-corridor", "--obstacles", "3", "-o", "s.json"], ["--obstacles: ", "own walls"]),
    (["generate", "no-such-family", "-o", "s.json"], ["error: family: unknown 'no-such-family'"]),
    (["demo", "--family", "no-such-family", "--out", "d"], ["pdmsim demo: error: --family: unknown"]),
])
def test_a_generator_refusal_names_the_option_typed(tmp_path, argv, needles):
    refused(*pdmsim(*argv, cwd=tmp_path), *needles)
    assert list(tmp_path.iterdir()) == []


def test_simulate_says_where_the_video_went(tmp_path):
    (tmp_path / "s.json").write_text(json.dumps(scenario_dict()))
    assert pdmsim("plan", "s.json", "--method", "pp", "-o", "p.json", cwd=tmp_path)[0] == 0
    code, out, err = pdmsim("simulate", "s.json", "p.json", "--video", "v.gif", "--size", "64x48",
                            cwd=tmp_path)
    assert code == 0, err
    assert out.strip().splitlines()[-1] == "wrote v.gif: 64x48 video, top camera"
    assert (tmp_path / "v.gif").stat().st_size > 0
