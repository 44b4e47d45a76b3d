"""The ``pdmsim`` command: one entry point; each subcommand lives in ``pdmsim/commands/``.

Exit status, the same for every subcommand: 0 success; 1 the plan is infeasible, made
contact, missed a goal or was not followed within the tracker's bound; 2 bad input or usage
(one line on stderr naming the file, agent or field; no traceback, no output written); 3 an
internal error (one line naming what failed; ``--debug`` or ``PDMSIM_DEBUG=1`` prints the
traceback). Ctrl-C and SIGTERM stop the command with no output written (130, 143); the
commands that save progress (``SAVES_PROGRESS``: dataset, train, bench) keep what they say
they saved and exit with the same status.

Outputs go only to the paths given. They are written to temporary files and renamed when
the command has finished, its summary included (:func:`pdmsim.fileio.deferred_commits`).

Time limits (``--time-limit`` of ``plan`` and ``project``) count from the command's start:
``args.started``, a ``time.perf_counter()`` value, is the process's start when the command
line is the process's own (``main()`` with no ``argv``), else the call of ``main``. Those
commands (``EXITS_AT_ONCE``) then end the process as soon as their output is written and
flushed, without the interpreter's teardown of the modules they loaded (for torch that is
slow, and no output of theirs depends on it).
"""
from __future__ import annotations

import argparse
import os
import sys
import textwrap
import time

from . import interrupts
from .commands import COMMANDS
from .commands.common import DEBUG_ENV, Parser
from .errors import InputError


def _version() -> str:
    from . import __version__

    return __version__


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The parser; with ``command``, only that subcommand's options are built (the others'
    can import heavy modules: the sampler's defaults import torch)."""
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--debug", action="store_true", default=argparse.SUPPRESS,
                        help=f"print the traceback of an internal error (or set {DEBUG_ENV}=1)")
    ap = Parser(prog="pdmsim", parents=[common],
                description="Plan collision-free trajectories for teams of disc robots and prove "
                            "them in MuJoCo.",
                epilog=textwrap.fill(
                    "Exit status: 0 success; 1 the plan is infeasible, made contact or missed a "
                    "goal; 2 bad input or usage; 3 an internal error; 130 / 143 stopped by "
                    "Ctrl-C / SIGTERM. `pdmsim COMMAND --help` describes each command and "
                    "ends with examples.", 79))
    ap.add_argument("--version", action="version", version=f"pdmsim {_version()}")
    sub = ap.add_subparsers(dest="command", required=True, parser_class=Parser, metavar="COMMAND")
    for name, mod in COMMANDS.items():
        p = sub.add_parser(name, parents=[common], help=mod.HELP)
        if command is None or command == name:
            mod.add_arguments(p)
    return ap


def _silence_stdout() -> None:
    """Point the process's stdout at /dev/null, so that the interpreter's final flush of a
    closed or full stdout does not print a second error."""
    try:
        fd = sys.stdout.fileno()
    except (AttributeError, OSError, ValueError):
        return
    try:
        null = os.open(os.devnull, os.O_WRONLY)
        os.dup2(null, fd)
        os.close(null)
    except OSError:
        pass


def _run(args) -> int:
    """Run the subcommand; a signal its solver swallowed still ends it (see ``interrupts``)."""
    from .fileio import deferred_commits

    mod = COMMANDS[args.command]
    saves = getattr(mod, "SAVES_PROGRESS", False)
    with deferred_commits():
        interrupts.arm(repeat=not saves)
        try:
            code = mod.run(args)
        finally:
            interrupts.disarm()  # no signal may cut the abort or the commit of the outputs
        sig = interrupts.received()
        if sig is not None:
            if not saves:
                raise interrupts.exception(sig)  # the deferred outputs are dropped
            code = interrupts.exit_status(sig)
        sys.stdout.flush()  # a full or closed stdout fails here, before any output is renamed
    return code


def process_start() -> float:
    """The ``time.perf_counter()`` value at which this process started (Linux's
    /proc/self/stat, to its clock tick), or now where that cannot be read."""
    now = time.perf_counter()
    try:
        with open("/proc/self/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()  # after the name: field 3 onwards
        age = time.clock_gettime(time.CLOCK_BOOTTIME) - int(fields[19]) / os.sysconf("SC_CLK_TCK")  # field 22
    except (OSError, ValueError, IndexError, AttributeError):
        return now
    return now - age if age >= 0 else now


def _exit_at_once(code: int) -> None:
    """End the process now with ``code``: stdout and stderr flushed, no interpreter teardown."""
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):
            pass
    os._exit(code)


def main(argv=None) -> int:
    """Run one command; returns its exit status (see the module docstring). With no ``argv``
    (the process's own command line) time limits count from the process's start, and a
    command that ``EXITS_AT_ONCE`` ends the process instead of returning."""
    started = process_start() if argv is None else time.perf_counter()
    state = {}
    code = _main(list(sys.argv[1:] if argv is None else argv), started, state)
    if argv is None and getattr(COMMANDS.get(state.get("command")), "EXITS_AT_ONCE", False):
        _exit_at_once(code)
    return code


def _main(argv: list, started: float, state: dict) -> int:
    debug = bool(os.environ.get(DEBUG_ENV)) or "--debug" in argv
    command = "pdmsim"
    with interrupts.install():
        try:
            word = next((t for t in argv if not t.startswith("-")), None)
            args = build_parser(word if word in COMMANDS else None).parse_args(argv)
            command = f"pdmsim {args.command}"
            state["command"] = args.command
            args.started = started
            return _run(args)
        except InputError as err:
            interrupts.disarm()
            msg = str(err)
            print(msg if msg.startswith("pdmsim") else f"{command}: error: {msg}", file=sys.stderr)
            return 2
        except BrokenPipeError:  # stdout closed early (e.g. piped into head): stop quietly
            interrupts.disarm()
            _silence_stdout()
            return 141
        except interrupts.Terminated:
            interrupts.disarm()
            print(f"{command}: terminated (SIGTERM); nothing written", file=sys.stderr)
            return 143
        except KeyboardInterrupt:
            interrupts.disarm()
            print(f"{command}: interrupted; nothing written", file=sys.stderr)
            return 130
        except OSError as err:  # the disk, a folder or stdout refused what we wrote
            interrupts.disarm()
            where = err.filename or "output"
            print(f"{command}: error: {where}: {err.strerror or err}; nothing written", file=sys.stderr)
            _silence_stdout()
            return 2
        except Exception as err:  # noqa: BLE001 - the contract: one line, exit 3
            interrupts.disarm()
            if debug:
                import traceback

                traceback.print_exc()
            what = " ".join(str(err).split())[:300]
            print(f"{command}: internal error: {type(err).__name__}: {what}"
                  + ("" if debug else f" (run with --debug or {DEBUG_ENV}=1 for the traceback)"),
                  file=sys.stderr)
            return 3


if __name__ == "__main__":
    sys.exit(main())
