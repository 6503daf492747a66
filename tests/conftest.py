"""Test-session settings.

numpy/scipy's OpenBLAS threads its LAPACK calls even on the small matrices of
this package (TVLQR's matrix exponentials, least squares in the simulator);
on a 2-core machine running several jobs that made them up to 60x slower. The
``trackleg`` command defaults to one thread (``trackleg_cli``); so do the
tests, before numpy is imported. Set OPENBLAS_NUM_THREADS to override.
"""

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
