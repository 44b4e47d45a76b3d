"""The subcommands, one module each, in the order ``pdmsim --help`` lists them.

A module defines ``NAME``, ``HELP`` (one line), ``add_arguments(parser)`` (which may import
what its options need; the command builds only the chosen subcommand's) and
``run(args) -> exit status``; one that keeps partial results on Ctrl-C or SIGTERM sets
``SAVES_PROGRESS = True`` (``pdmsim.cli`` then keeps what it wrote).
"""
from __future__ import annotations

from . import bench, check, dataset, demo, generate, plan, plot, project, simulate, train

COMMANDS = {m.NAME: m for m in (generate, plan, check, project, simulate, plot, demo, dataset,
                                bench, train)}
