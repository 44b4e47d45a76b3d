"""pdmsim pins numpy's OpenBLAS to one thread when it is imported before numpy (pdmsim.threads)."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

# Prints OPENBLAS_NUM_THREADS and the thread count of the OpenBLAS that numpy loaded (-1 where
# that library exports no such call), after the imports given in argv[1].
PROBE = r"""
import ctypes, glob, os, sys
exec(sys.argv[1])
import numpy
n = -1
for lib in glob.glob(os.path.join(os.path.dirname(numpy.__file__) + ".libs", "libscipy_openblas*.so*")):
    so = ctypes.CDLL(lib)
    for name in ("scipy_openblas_get_num_threads64_", "openblas_get_num_threads64_", "openblas_get_num_threads"):
        if hasattr(so, name):
            n = getattr(so, name)()
            break
print(os.environ.get("OPENBLAS_NUM_THREADS"), n)
"""


def _probe(imports: str, **env) -> tuple[str, int]:
    base = {k: v for k, v in os.environ.items() if k not in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS")}
    out = subprocess.run([sys.executable, "-c", PROBE, imports], capture_output=True, text=True, check=True,
                         cwd=ROOT, env={**base, "PYTHONPATH": str(ROOT), **env}).stdout.split()
    return out[0], int(out[1])


def test_importing_planners_before_numpy_gives_one_blas_thread():
    var, threads = _probe("import planners")
    assert var == "1"
    assert threads in (1, -1)  # -1: this numpy's OpenBLAS does not say; the variable is set


def test_a_users_own_setting_is_kept():
    var, threads = _probe("import pdmsim", OPENBLAS_NUM_THREADS="2")
    assert var == "2"
    assert threads in (2, -1)


def test_numpy_imported_first_is_left_alone():
    var, _ = _probe("import numpy; import pdmsim")
    assert var == "None"
