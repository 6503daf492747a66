"""The compile cache cannot crash the process (issue 16, item 1).

Every cached library carries a manifest (size, SHA-256); a truncated file, one
with random bytes written into it, or an old file with no manifest that kills
the process that loads it is detected before (or, for the last, without) the
loader running in this process: it is rebuilt with one CacheWarning naming the
file, and the results are the same bit for bit.

The env runs are child processes, so that a crash fails the test instead of
killing pytest.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import warnings

import casadi as ca
import numpy as np
import pytest

from trackleg_gym.errors import CacheWarning
from trackleg_gym.sim import compiled

pytestmark = pytest.mark.skipif(compiled._compiler() is None, reason="needs a C compiler")

_ENV_RUN = r"""
import json, sys, warnings
import numpy as np, gymnasium as gym, trackleg_gym
warnings.simplefilter("always")
with warnings.catch_warnings(record=True) as w:
    warnings.simplefilter("always")
    env = gym.make(sys.argv[1])
    obs, _ = env.reset(seed=3)
    rng = np.random.default_rng(0)
    out = [obs.tolist()]
    for _ in range(15):
        obs, r, term, trunc, info = env.step(rng.uniform(-1, 1, env.action_space.shape).astype(np.float32))
        out.append(obs.tolist())
        if term or trunc:
            obs, _ = env.reset(seed=4)
print(json.dumps({"obs": out, "warnings": [f"{type(x.message).__name__}: {x.message}" for x in w],
                  "backend": env.unwrapped.sim.compiled_backend() if hasattr(env.unwrapped, "sim") else "?"}))
"""


def _run_env(cache, env_id="TrackLeg/TrackedEllipse-v0"):
    # (every function compiled at once: the runs are too short to compile any on demand)
    envv = dict(os.environ, TRACKLEG_CACHE_DIR=str(cache), TRACKLEG_COMPILE_AFTER="0")
    p = subprocess.run([sys.executable, "-c", _ENV_RUN, env_id], capture_output=True, text=True, env=envv,
                       timeout=900, check=False)
    assert p.returncode == 0, f"exit {p.returncode}\n{p.stderr[-3000:]}"
    return json.loads(p.stdout.strip().splitlines()[-1])


def _libraries(cache):
    return sorted(cache.glob("tl_*.so"))


def _truncate(f):
    os.truncate(f, f.stat().st_size // 2)


def _scribble(f, seed):
    rng = np.random.default_rng(seed)
    b = bytearray(f.read_bytes())
    idx = rng.integers(0, len(b), 256)
    b_arr = np.frombuffer(bytes(b), np.uint8).copy()
    b_arr[idx] = rng.integers(0, 256, idx.size, dtype=np.uint8)
    with open(f, "r+b") as fh:  # in place, as a disk error would
        fh.write(b_arr.tobytes())


@pytest.mark.parametrize("damage", ["truncate", "random-bytes", "truncate-no-manifest"])
def test_env_survives_a_damaged_cache_with_the_same_results(tmp_path, damage):
    cache = tmp_path / "cache"
    ref = _run_env(cache)
    libs = _libraries(cache)
    assert libs and all(compiled._manifest_path(f).exists() for f in libs)
    for i, f in enumerate(libs):
        if damage == "random-bytes":
            _scribble(f, i)
        else:
            _truncate(f)
        if damage == "truncate-no-manifest":  # an older cache: only a child process may load it
            compiled._manifest_path(f).unlink()
    got = _run_env(cache)
    assert got["obs"] == ref["obs"]  # bit for bit (JSON floats round-trip)
    warned = [w for w in got["warnings"] if w.startswith("CacheWarning")]
    # one warning per damaged file, each naming it
    assert sorted(w.split(" is damaged")[0].split("compile cache: ")[1] for w in warned) == [str(f) for f in libs]
    assert not any(w.startswith("DegradedWarning") for w in got["warnings"])
    # repaired: the next run loads silently
    again = _run_env(cache)
    assert again["obs"] == ref["obs"] and not again["warnings"]
    assert all(compiled._manifest_path(f).exists() for f in _libraries(cache))


def _square_plus(n):
    x = ca.SX.sym("x", n)
    return ca.Function("f", [x], [ca.vertcat(x * x + 1, ca.sin(x))])


def test_compile_function_rebuilds_damaged_scalar_and_lane_libraries(tmp_path, monkeypatch):
    """The scalar library and the SIMD lane library (batches >= LANE_MIN_ROWS) alike."""
    monkeypatch.setenv("TRACKLEG_CACHE_DIR", str(tmp_path))
    key = f"test-reliability-{os.getpid()}"
    X = np.random.default_rng(1).normal(size=(compiled.LANE_MIN_ROWS + 5, 3))
    monkeypatch.setattr(compiled, "_OPENED", {})
    # a fresh process's memory files: a long test session keeps more libraries loaded than
    # the memory-file cap (_MAX_MEMFDS); past it a library loads by path, and the loader
    # hands back the first load's mapping for the rebuilt file at the same path
    monkeypatch.setattr(compiled, "_MEMFDS", set())
    f = compiled.compile_function(key, lambda: _square_plus(3), 3, 6, backend="c")
    y1, Y1 = f(X[0]), f.batch(X)
    libs = _libraries(tmp_path)
    if compiled._lane_width() > 1:
        assert any(p.name.endswith("_lanes.so") for p in libs)
    for i, p in enumerate(libs):
        _scribble(p, 10 + i)
    monkeypatch.setattr(compiled, "_OPENED", {})  # a fresh process's view
    monkeypatch.setattr(compiled, "_MEMFDS", set())
    monkeypatch.setattr(compiled, "_WARNED", set())
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        g = compiled.compile_function(key, lambda: _square_plus(3), 3, 6, backend="c")
        y2, Y2 = g(X[0]), g.batch(X)
    assert g.backend == "c"
    np.testing.assert_array_equal(y1, y2)
    np.testing.assert_array_equal(Y1, Y2)
    msgs = [str(x.message) for x in w if issubclass(x.category, CacheWarning)]
    assert sorted(m.split(" is damaged")[0].removeprefix("compile cache: ") for m in msgs) == [str(p) for p in libs]


def test_manifest_mismatch_and_garbage_manifest_are_named(tmp_path):
    so = tmp_path / "tl_x.so"
    so.write_bytes(b"\x7fELF not really")
    compiled._manifest_path(so).write_text(json.dumps({"version": 1, "size": so.stat().st_size,
                                                       "sha256": "0" * 64}))
    data, why = compiled._cached_bytes(so, "tl_batch")
    assert data is None and "SHA-256" in why
    compiled._manifest_path(so).write_text("{not json")
    data, why = compiled._cached_bytes(so, "tl_batch")
    assert data is None and "manifest" in why and "tl_x.so.json" in why
    compiled._manifest_path(so).unlink()
    data, why = compiled._cached_bytes(so, "tl_batch")  # no manifest: loaded in a child, which fails
    assert data is None and why


def test_no_compiler_warns_once_per_process(tmp_path, monkeypatch):
    monkeypatch.setenv("TRACKLEG_CACHE_DIR", str(tmp_path))
    monkeypatch.setattr(compiled, "_compiler", lambda: None)
    monkeypatch.setattr(compiled, "_DEGRADED", set())
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        a = compiled.compile_function("k1", lambda: _square_plus(2), 2, 4)
        b = compiled.compile_function("k2", lambda: _square_plus(2), 2, 4)
    assert a.backend == b.backend == "casadi"
    msgs = [str(x.message) for x in w if x.category.__name__ == "DegradedWarning"]
    assert len(msgs) == 1 and "no C compiler" in msgs[0]


def test_unwritable_cache_warns_with_the_reason(tmp_path, monkeypatch):
    """A cache directory that cannot be created (its parent is a regular file;
    root ignores permission bits, so chmod would not do)."""
    blocker = tmp_path / "file"
    blocker.write_text("x")
    monkeypatch.setenv("TRACKLEG_CACHE_DIR", str(blocker / "cache"))
    monkeypatch.setattr(compiled, "_DEGRADED", set())
    monkeypatch.setattr(compiled, "COMPILE_AFTER", 1)  # compiled (tried) at its first input
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        a = compiled.compile_function("k3", lambda: _square_plus(2), 2, 4)
        np.testing.assert_allclose(a(np.array([1.0, 2.0])), [2, 5, np.sin(1), np.sin(2)])
    assert a.backend == "casadi"
    msgs = [str(x.message) for x in w if x.category.__name__ == "DegradedWarning"]
    assert len(msgs) == 1 and str(blocker / "cache") in msgs[0]


@pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")
def test_backend_c_still_raises_when_compiling_is_impossible(tmp_path, monkeypatch):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    monkeypatch.setenv("TRACKLEG_CACHE_DIR", str(blocker / "cache"))
    with pytest.raises(OSError):
        compiled.compile_function("k4", lambda: _square_plus(2), 2, 4, backend="c")
