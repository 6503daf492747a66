"""IPOPT's MUMPS runs its BLAS (CasADi's bundled OpenBLAS) on one thread unless
the environment sets the thread count (planners.nlp.blas_threads)."""

from __future__ import annotations

import os
import subprocess
import sys

_PROBE = """
import ctypes
from pathlib import Path
import casadi as ca
from planners import solve, tasks
solve(tasks.get("tracked_ellipse"), max_iter=2)
lib = ctypes.CDLL(str(Path(ca.__file__).parent / "libcasadi-tp-openblas.so.0"))
print(lib.openblas_get_num_threads())
"""


def _threads(extra: dict) -> int:
    env = {k: v for k, v in os.environ.items() if k not in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS")}
    env.update(extra)
    out = subprocess.run([sys.executable, "-c", _PROBE], env=env, capture_output=True, text=True, timeout=300,
                         cwd=os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    assert out.returncode == 0, out.stderr[-2000:]
    return int(out.stdout.strip().splitlines()[-1])


def test_mumps_blas_runs_on_one_thread_unless_the_environment_says():
    assert _threads({}) == 1
    assert _threads({"OPENBLAS_NUM_THREADS": "2"}) == min(2, os.cpu_count())  # (OpenBLAS caps at the cores)
