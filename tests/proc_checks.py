"""Process checks shared by the tests that SIGKILL a parent and look for its
workers (Linux: reads /proc)."""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path


def children(pid: int, cmd_contains: bytes | None = None) -> list[int]:
    """Live (not zombie) processes whose parent is ``pid`` (and whose command
    line contains ``cmd_contains``, if given)."""
    out = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            fields = (d / "stat").read_text().rsplit(")", 1)[1].split()
            cmd = (d / "cmdline").read_bytes() if cmd_contains is not None else b""
        except OSError:
            continue
        if int(fields[1]) == pid and fields[0] != "Z" and (cmd_contains is None or cmd_contains in cmd):
            out.append(int(d.name))
    return out


def alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def assert_workers_die_with_parent(parent, workers: list[int], within: float = 5.0) -> None:
    """SIGKILL ``parent`` (a Popen) and assert that none of ``workers`` is
    alive ``within`` seconds later; kills any survivor before failing."""
    try:
        parent.send_signal(signal.SIGKILL)
        parent.wait(timeout=10)
        t1 = time.monotonic()
        while time.monotonic() - t1 < within and any(alive(w) for w in workers):
            time.sleep(0.05)
        left = [w for w in workers if alive(w)]
        assert not left, f"workers {left} outlived their parent by {within} s"
    finally:
        if parent.poll() is None:
            parent.kill()
        for w in workers:  # only if the test failed: do not leave them running
            if alive(w):
                os.kill(w, signal.SIGKILL)
