"""One BLAS thread for numpy and scipy, chosen once, at import, before numpy is imported.

numpy and scipy hand their dense products (``x @ y`` of vectors, small matrix products) to
OpenBLAS, which splits each product over one thread per core. pdmsim's numerical work is
vector-sized -- a projection's rows and line searches, the referee's tests -- and a process
runs on one core (the benchmark's workers are the parallelism). On a machine whose cores are
busy with other work, each split product then waits for a thread that has no core, and a dot
product that takes a fraction of a millisecond takes tens (docs/scale.md has the figures).

So unless the user chose (``OPENBLAS_NUM_THREADS`` set), ``pdmsim`` and ``planners`` import
this module first and pin OpenBLAS to one thread. OpenBLAS reads the variable when it is
loaded, so this only acts when numpy is not imported yet (the command line, and programs that
import pdmsim or planners before numpy). torch's own thread pool (MKL, OpenMP) is untouched.
"""
from __future__ import annotations

import os
import sys

if "numpy" not in sys.modules:
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
