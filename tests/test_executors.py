"""Every process pool of training (DAgger rollouts, evaluation blocks, demos)
ends with its parent: a SIGKILLed parent leaves no worker behind (they would
go on planning and writing files)."""

from __future__ import annotations

import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
from proc_checks import assert_workers_die_with_parent, children

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_worker_pool_dies_with_its_parent(tmp_path):
    script = tmp_path / "parent.py"
    flags = tmp_path / "started"
    flags.mkdir()
    script.write_text(textwrap.dedent(f"""
        import os, time
        from training.executors import WorkerPool

        def job(i):
            open(os.path.join({str(flags)!r}, str(os.getpid())), "w").close()
            time.sleep(60.0)

        if __name__ == "__main__":
            with WorkerPool(2) as pool:
                for _ in pool.run(job, [0, 1]):
                    pass
    """))
    p = subprocess.Popen([sys.executable, str(script)], cwd=ROOT, stdout=subprocess.DEVNULL,
                         stderr=subprocess.DEVNULL)
    workers: list[int] = []
    try:
        t0 = time.time()
        while time.time() - t0 < 120:
            # the two workers, once each is inside its job
            workers = [int(f.name) for f in flags.iterdir()]
            if len(workers) >= 2:
                break
            assert p.poll() is None, "the parent ended before the test could kill it"
            time.sleep(0.05)
        assert len(workers) >= 2, workers
        assert all(w in children(p.pid) for w in workers)
    finally:
        assert_workers_die_with_parent(p, workers)
