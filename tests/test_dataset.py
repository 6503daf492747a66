"""Datasets of the env's own transitions, that check themselves (issue 15 item 1, issue 16 items 4-5).

What is proved:

* an episode stores what the tracking env returned when stepped with the
  planned actions: replaying the stored actions from the stored start
  reproduces the stored observations and rewards exactly, and the episode
  ends where the env ends it (no step after a termination);
* every episode file has its SHA-256 in the manifest; a resumed run finds a
  truncated, an emptied and a byte-flipped file, says which, and makes them
  again; a file without a manifest line (its writer was killed before the
  line) is checked by reading it back;
* every loading error names the file: damaged episodes, pickled content, a
  garbage ``dataset.json``, a checksum mismatch;
* the Minari export loads with ``minari.load_dataset``, its
  ``recover_environment()`` replays each episode (by its stored reset
  options and actions) to the stored observations, and its metadata names
  the env spec, the expert settings and the package version;
* demo workers die with their parent: SIGKILL the parent of
  ``trackleg demos --workers 2`` and no worker is left within 5 s.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from proc_checks import assert_workers_die_with_parent, children

import trackleg_gym  # noqa: F401
from training import demos
from training.dataset import (
    MANIFEST,
    DatasetError,
    episode_path,
    file_sha256,
    load_demos,
    read_manifest,
    verify_episode,
)

ENV = "TrackLeg/TrackedEllipse-v0"
ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def made(tmp_path_factory):
    out = tmp_path_factory.mktemp("demos") / "te"
    rep = demos.generate(ENV, 3, out, seed=0, workers=1, progress=False)
    assert rep.written == 3 and not rep.failed
    return out


def test_episodes_are_the_envs_transitions_and_replay_exactly(made):
    ds = load_demos(made)
    env = gym.make(ds.meta.env_id, **ds.meta.env_kwargs)
    for ep in ds.episodes():
        T = ep.steps
        assert ep.has_transitions
        assert ep.rewards.shape == ep.terminations.shape == ep.truncations.shape == (T,)
        ends = ep.terminations | ep.truncations
        assert ends[-1] and not ends[:-1].any()  # it ends where the env ends it, not later
        assert ep.infos["is_success"].shape == (T + 1,) and ep.infos["mode"].shape == (T + 1,)
        assert bool(ep.infos["is_success"][-1]) == bool(ep.terminations[-1] and ep.infos["failure"][-1] == "")
        obs, infos = demos.replay_episode(ep, env)
        np.testing.assert_array_equal(obs, ep.observations)
        np.testing.assert_array_equal([i["reward_tracking"] for i in infos[1:]], ep.infos["reward_tracking"][1:])
        # the rewards are the env's: the sum of their terms
        terms = sum(ep.infos[k][1:] for k in ("reward_tracking", "reward_effort", "reward_success",
                                                "reward_failure"))
        np.testing.assert_allclose(ep.rewards, terms, rtol=0, atol=1e-12)


def test_every_file_has_its_checksum_in_the_manifest(made):
    man = read_manifest(made)
    for s in (0, 1, 2):
        p = episode_path(made, s)
        assert man[p.name]["sha256"] == file_sha256(p) and man[p.name]["bytes"] == p.stat().st_size
        assert verify_episode(made, s) is None


def test_resume_makes_damaged_files_again_and_names_them(made, tmp_path):
    import shutil

    out = tmp_path / "d"
    shutil.copytree(made, out)
    p0, p1, p2 = (episode_path(out, s) for s in (0, 1, 2))
    p0.write_bytes(p0.read_bytes()[: p0.stat().st_size // 2])  # truncated
    p1.write_bytes(b"")  # emptied
    b = bytearray(p2.read_bytes())
    b[len(b) // 2] ^= 0xFF  # one byte flipped, same size
    p2.write_bytes(bytes(b))
    for s in (0, 1, 2):
        assert verify_episode(out, s) is not None
    with pytest.warns(UserWarning) as rec:
        rep = demos.generate(ENV, 3, out, seed=0, progress=False)
    said = " ".join(str(w.message) for w in rec)
    for p in (p0, p1, p2):
        assert str(p) in said
    assert rep.written == 3 and rep.skipped == 0
    ds = load_demos(out)
    for s in (0, 1, 2):
        assert verify_episode(out, s) is None
        assert ds.episode(s).has_transitions
    # a sound file without a manifest line is read back, accepted and recorded
    (out / MANIFEST).write_text("")
    again = demos.generate(ENV, 3, out, seed=0, progress=False)
    assert again.skipped == 3 and again.written == 0
    assert set(read_manifest(out)) == {p0.name, p1.name, p2.name}


def test_every_loading_error_names_the_file(made, tmp_path):
    import shutil

    out = tmp_path / "d"
    shutil.copytree(made, out)
    p = episode_path(out, 1)
    good = p.read_bytes()
    b = bytearray(good)
    b[len(b) // 2] ^= 0xFF
    p.write_bytes(bytes(b))
    with pytest.raises(DatasetError, match=str(p)):
        load_demos(out).episode(1)  # checksum
    (out / MANIFEST).write_text("")  # no checksum to compare: the content itself must fail, named
    p.write_bytes(good[: len(good) // 2])
    with pytest.raises(DatasetError, match=str(p)):
        load_demos(out).episode(1)
    with pytest.raises(ValueError, match=str(p)):
        list(load_demos(out).episodes())
    np.savez(p, seed=np.array([{"a": 1}], dtype=object))  # pickled content
    with pytest.raises(DatasetError, match=str(p)):
        load_demos(out).episode(1)
    (out / "dataset.json").write_text("{garbage")
    with pytest.raises(DatasetError, match=str(out / "dataset.json")):
        load_demos(out)


def _minari_env(tmp_path, monkeypatch):
    pytest.importorskip("minari")
    pytest.importorskip("h5py")
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))


def test_minari_export_loads_recovers_the_env_and_replays(made, tmp_path, monkeypatch):
    _minari_env(tmp_path, monkeypatch)
    import minari

    from training.dataset import export_minari

    export_minari(made, "trackleg/TrackedEllipse/expert-v0")
    mds = minari.load_dataset("trackleg/TrackedEllipse/expert-v0")
    ds = load_demos(made)
    assert mds.total_episodes == 3 and mds.total_steps == sum(e.steps for e in ds.episodes())
    md = mds.storage.metadata
    assert json.loads(md["env_spec"])["id"] == ENV
    assert json.loads(md["trackleg_expert"]) == json.loads(json.dumps(dict(ds.meta.planner)))
    assert md["trackleg_version"] and md["trackleg_version"] != "unknown"
    env = mds.recover_environment()
    metas = list(mds.storage.get_episode_metadata(range(3)))
    for ep, meta, own in zip(mds.iterate_episodes(), metas, ds.episodes()):
        np.testing.assert_array_equal(ep.observations, own.observations)
        np.testing.assert_array_equal(ep.rewards, own.rewards)
        obs, _ = env.reset(seed=int(meta["seed"]), options=meta["options"])
        out = [obs]
        for a in ep.actions:
            obs, r, te, tr, _ = env.step(a)
            out.append(obs)
        assert te or tr
        np.testing.assert_array_equal(np.array(out), ep.observations)
    with pytest.raises(ValueError, match="exists already"):
        export_minari(made, "trackleg/TrackedEllipse/expert-v0")


def test_cli_demos_format_minari(tmp_path, monkeypatch):
    _minari_env(tmp_path, monkeypatch)
    out = tmp_path / "d"
    cmd = [sys.executable, "-m", "trackleg_cli", "demos", ENV, "--episodes", "1", "--out", str(out),
           "--format", "minari", "--dataset-id", "trackleg/TrackedEllipse/test-v0", "--no-progress"]
    p = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=600,
                       env={**os.environ, "MINARI_DATASETS_PATH": str(tmp_path / "minari")})
    assert p.returncode == 0, p.stderr[-2000:]
    assert "Minari dataset trackleg/TrackedEllipse/test-v0: 1 episodes" in p.stdout
    import minari

    assert minari.load_dataset("trackleg/TrackedEllipse/test-v0").total_episodes == 1


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_workers_die_with_their_parent(tmp_path):
    out = tmp_path / "d"
    cmd = [sys.executable, "-m", "trackleg_cli", "demos", ENV, "--episodes", "40", "--out", str(out),
           "--workers", "2", "--nodes", "201", "--no-progress"]
    p = subprocess.Popen(cmd, cwd=ROOT, env={**os.environ, "OMP_NUM_THREADS": "1"},
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    workers: list[int] = []
    try:
        t0 = time.time()
        while time.time() - t0 < 300:
            workers = children(p.pid, b"spawn_main")
            if len(workers) >= 2 and len(list(out.glob("ep-*.npz"))) >= 2:
                break
            assert p.poll() is None, "the run ended before the test could kill it"
            time.sleep(0.05)
        assert len(workers) >= 2, workers
    finally:
        assert_workers_die_with_parent(p, workers)
