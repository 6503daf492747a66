"""Every process pool of training (DAgger rollouts, evaluation blocks, demos)
ends with its parent: a SIGKILLed parent leaves no worker behind (they would
go on planning and writing files)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _children(pid: int) -> list[int]:
    out = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            fields = (d / "stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid and fields[0] != "Z":
            out.append(int(d.name))
    return out


def _alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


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
            # the two spawned workers (the resource tracker is a child too)
            # the two workers, once each is inside its job
            workers = [int(f.name) for f in flags.iterdir()]
            if len(workers) >= 2:
                break
            assert p.poll() is None, "the parent ended before the test could kill it"
            time.sleep(0.05)
        assert len(workers) >= 2, workers
        assert all(w in _children(p.pid) for w in workers)
        p.send_signal(signal.SIGKILL)
        p.wait(timeout=10)
        t1 = time.monotonic()
        while time.monotonic() - t1 < 5 and any(_alive(w) for w in workers):
            time.sleep(0.05)
        left = [w for w in workers if _alive(w)]
        assert not left, f"workers {left} outlived their parent by 5 s"
    finally:
        if p.poll() is None:
            p.kill()
        for w in workers:
            if _alive(w):
                os.kill(w, signal.SIGKILL)
