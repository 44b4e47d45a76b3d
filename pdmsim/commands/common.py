"""What the subcommands share: the one-line-error parser, bounded option types, loading a
scenario with its plan, and checks on output paths.

Every subcommand module (``pdmsim/commands/<name>.py``) defines ``NAME``, ``HELP`` (one line
for ``pdmsim --help``), ``add_arguments(parser)`` and ``run(args) -> exit status``.
"""
from __future__ import annotations

import argparse
import math
import os
import sys
from pathlib import Path

from pdmsim.errors import InputError

DEBUG_ENV = "PDMSIM_DEBUG"
MAX_SEED = 2**63 - 1
MAX_TIME_LIMIT_S = 86_400.0
MAX_VIDEO_SIZE = (1920, 1080)  # the world's off-screen framebuffer (pdmsim/world.py)
MIN_VIDEO_SIZE = 16


class Parser(argparse.ArgumentParser):
    """argparse that reports usage errors on one line (exit 2) instead of a usage block, and
    prints its epilog (the examples) as written, one command a line."""

    def format_help(self) -> str:
        epilog, self.epilog = self.epilog, None
        try:
            text = super().format_help()
        finally:
            self.epilog = epilog
        return text + (f"\n{epilog.rstrip()}\n" if epilog else "")

    def error(self, message):
        raise InputError(f"{self.prog}: error: {message}")


# --------------------------------------------------------------- option types


def int_in(lo: int, hi: int, what: str):
    """An argparse type: an integer in [lo, hi]; the message names ``what``."""
    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if not lo <= v <= hi:
            raise argparse.ArgumentTypeError(f"{what} must be between {lo} and {hi}, got {v}")
        return v
    parse.__name__ = what
    return parse


def float_in(lo: float, hi: float, what: str, open_lo: bool = False):
    """An argparse type: a finite number in [lo, hi] (or (lo, hi] with ``open_lo``)."""
    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
        if not (math.isfinite(v) and (v > lo if open_lo else v >= lo) and v <= hi):
            raise argparse.ArgumentTypeError(
                f"{what} must be {'>' if open_lo else '>='} {lo:g} and <= {hi:g}, got {text}")
        return v
    parse.__name__ = what
    return parse


def size(text: str) -> tuple[int, int]:
    """An argparse type: WIDTHxHEIGHT in pixels within the framebuffer's limits."""
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT such as 640x480, got {text!r}") from None
    (wmax, hmax), lo = MAX_VIDEO_SIZE, MIN_VIDEO_SIZE
    if not (lo <= w <= wmax and lo <= h <= hmax):
        raise argparse.ArgumentTypeError(f"size must be between {lo}x{lo} and {wmax}x{hmax}, got {text}")
    return w, h


seed = int_in(0, MAX_SEED, "seed")
count = int_in(0, 100_000, "count")
time_limit = float_in(0.0, MAX_TIME_LIMIT_S, "time limit", open_lo=True)


def renamed(err: InputError, names: dict[str, str]) -> InputError:
    """The library's message with its argument's name (``n_agents:``) replaced by the option
    that set it (``--agents:``), so that the user reads the flag they typed."""
    msg = str(err)
    for name, flag in names.items():
        if msg.startswith(f"{name}:"):
            return InputError(flag + msg[len(name):])
    return err


GENERATOR_OPTIONS = {"n_agents": "--agents", "n_obstacles": "--obstacles", "seed": "--seed"}


def examples(p, *lines: str) -> None:
    """Set the subcommand's epilog: commands that run as written, one a line, each after
    those before it (the first makes the files the others read)."""
    p.epilog = "examples:\n" + "\n".join(f"  {line}" for line in lines)


def out_option(p, what: str) -> None:
    p.add_argument("-o", "--out", required=True, metavar="FILE",
                   help=f"{what} (required; its folder must exist; written when the command "
                        "has finished)")


def progress_option(p) -> None:
    p.add_argument("--no-progress", action="store_true",
                   help="no progress bar (there is none either when stderr is not a terminal)")


# --------------------------------------------------------------- loading and writing


def note(message: str) -> None:
    print(f"pdmsim: note: {message}", file=sys.stderr)


def _format_of(path) -> str | None:
    """The ``format`` field of a JSON file, or None (unreadable, not an object)."""
    from pdmsim.fileio import read_json

    try:
        d = read_json(path)
    except InputError:
        return None
    return d.get("format") if isinstance(d, dict) else None


def load_pair(scenario_path, plan_path):
    """(Scenario, Plan), with a hint when the two look swapped and a note when the plan was
    made for a scenario of another name."""
    from pdmsim.plan import FORMAT as PLAN_FORMAT, load_plan
    from pdmsim.scenario import FORMAT as SCENARIO_FORMAT, load_scenario

    try:
        scn = load_scenario(scenario_path)
        pl = load_plan(plan_path, scenario=scn)
    except InputError as err:
        if _format_of(scenario_path) == PLAN_FORMAT and _format_of(plan_path) == SCENARIO_FORMAT:
            raise InputError(f"{scenario_path} is a plan and {plan_path} a scenario: the arguments "
                             "look swapped (the order is SCENARIO PLAN)") from None
        raise err from None
    if pl.scenario != scn.name:
        note(f"{plan_path} was made for scenario {pl.scenario!r}, not {scn.name!r} "
             f"({scenario_path}); checking it against {scenario_path} anyway")
    return scn, pl


def output(path, *inputs) -> None:
    """Check an output path (``fileio.check_output_path``) and that it is none of the inputs."""
    from pdmsim.fileio import check_output_path

    check_output_path(path)
    for src in inputs:
        if Path(src).exists() and Path(path).exists() and os.path.samefile(src, path):
            raise InputError(f"{path}: is also an input; write the output to another file")


def started(a) -> float:
    """The ``time.perf_counter()`` value at which the command started (``pdmsim.cli`` sets
    ``a.started``; now where a caller did not)."""
    import time

    return getattr(a, "started", None) or time.perf_counter()


def after_plan_seconds(scn) -> float:
    """Seconds that the command's own work after its planner returns costs on a plan of
    ``scn``'s shape, kept from the planner's time limit: the referee's check (counted as one
    check with the margins, ``planners.stop.check_seconds``) and the plan file's text,
    measured here by making that text for the straight line (and dropping it)."""
    import json
    import time

    from planners.stop import check_seconds

    from pdmsim.plan import Plan

    t0 = time.perf_counter()
    json.dumps(Plan(scn.name, "straight", scn.dt, scn.straight_line(), {}).to_dict(), indent=1)
    return check_seconds(scn) + time.perf_counter() - t0


def require_finite(positions, who: str) -> None:
    """A planner's output must be finite: anything else is a bug (exit 3), not bad input."""
    import numpy as np

    if not np.isfinite(np.asarray(positions, dtype=float)).all():
        raise RuntimeError(f"{who} returned non-finite positions")


def print_json(obj, where: str) -> None:
    from pdmsim.fileio import strict_json

    print(strict_json(obj, where))
