"""Run every benchmark in this folder (``make bench``); each prints its own ratios."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

here = Path(__file__).parent
scripts = sorted(p for p in here.glob("bench_*.py"))
if not scripts:
    sys.exit("no benchmark scripts found")
rc = 0
for p in scripts:
    print(f"\n===== {p.name} =====", flush=True)
    rc |= subprocess.call([sys.executable, str(p)] + sys.argv[1:])
sys.exit(rc)
