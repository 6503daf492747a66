"""The learning pipeline end to end on tiny budgets (machinery, not figures),
and the README learning table built from its summaries.

Each env's ``trackleg pipeline`` runs with 2 demos and 1 DAgger round: the
summary has the policy and the baselines evaluated on the same held-out seeds,
the learning-curve PNG is written, and ``scripts/learning_table.py`` turns the
summary into a table row whose figures are the summary's.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

ENVS = ["TrackLeg/TrackedEllipse-v0", "TrackLeg/RollingEllipse-v0", "TrackLeg/WheelRamp-v0",
        "TrackLeg/TrackedDoublePendulum-v0",
        pytest.param("TrackLeg/TrackedBicycle-v0", marks=pytest.mark.slow),
        pytest.param("TrackLeg/WheeledBicycle-v0", marks=pytest.mark.slow),
        pytest.param("TrackLeg/ArticulatedUGV-v0", marks=pytest.mark.slow)]


@pytest.mark.parametrize("env_id", ENVS)
def test_pipeline_end_to_end_on_a_tiny_budget(env_id, tmp_path):
    from training.pipeline import config_for, run

    cfg = config_for(env_id, demos=2, bc_steps=50, dagger_iterations=1, dagger_rollouts=1, final_steps=20,
                     eval_episodes=2, val_episodes=1)
    out = tmp_path / "run"
    s = run(out, env_id=env_id, config=cfg, seed=1, workers=1, progress=False, log=lambda *a: None,
            command="test")
    on_disk = json.loads((out / "summary.json").read_text())
    assert on_disk["env_id"] == env_id and on_disk["seed"] == 1 and on_disk["command"] == "test"
    assert on_disk["config"]["demos"] == 2
    assert s["demos"]["written"] + s["demos"]["failed"] == 2
    ev = on_disk["evaluation"]
    assert set(ev) == {"policy", "open-loop", "tvlqr"}
    # every controller on the same held-out seeds
    assert len({e["seed"] for e in ev.values()}) == 1 and ev["policy"]["seed"] == 100_000
    for name, e in ev.items():
        assert 0.0 <= e["success_rate"] <= 1.0, (name, e)
    # one validation point for BC, one per round, one for the final fit
    assert [c["round"] for c in on_disk["curve"]] == [0, 1, "final"]
    assert (out / "learning_curves.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (out / "dagger.pt").is_file() and (out / "policy.pt").is_file()
    # the evaluated policy is the best-validated one (ties: the later)
    best = max(on_disk["curve"], key=lambda c: (c["val_success"], -c["val_tracking_rms"]))
    assert on_disk["selected"]["val_success"] == best["val_success"]
    assert on_disk["selected"]["val_tracking_rms"] == best["val_tracking_rms"]
    # the table script reads it back
    r = subprocess.run([sys.executable, str(ROOT / "scripts" / "learning_table.py"), str(out)],
                       capture_output=True, text=True, check=True)
    row = [ln for ln in r.stdout.splitlines() if ln.startswith(f"| {env_id.split('/')[1][:-3]} |")]
    assert len(row) == 1
    assert f"{100 * ev['tvlqr']['success_rate']:.0f} %" in row[0]


def test_ugv_defaults_fit_fresh_rounds_the_others_keep_the_shared_defaults():
    from training.pipeline import PIPELINES, PipelineConfig

    for env_id, cfg in PIPELINES.items():
        if env_id == "TrackLeg/ArticulatedUGV-v0":
            assert cfg == PipelineConfig(fresh_rounds=True)
        else:
            assert cfg == PipelineConfig(), env_id


@pytest.mark.parametrize("env_id, flag, field, expected", [
    ("TrackLeg/ArticulatedUGV-v0", [], "fresh_rounds", True),
    ("TrackLeg/ArticulatedUGV-v0", ["--no-fresh-rounds"], "fresh_rounds", False),
    ("TrackLeg/ArticulatedUGV-v0", ["--fresh-rounds"], "fresh_rounds", True),
    ("TrackLeg/WheelRamp-v0", [], "select_best", True),
    ("TrackLeg/WheelRamp-v0", ["--no-select-best"], "select_best", False)])
def test_pipeline_cli_boolean_flags_override_the_env_default(env_id, flag, field, expected, monkeypatch):
    import training.pipeline
    from trackleg_cli import build_parser

    seen = {}
    monkeypatch.setattr(training.pipeline, "run", lambda out, env_id, config, **kw: seen.update(cfg=config))
    args = build_parser().parse_args(["pipeline", env_id, "--out", "/tmp/x"] + flag)
    assert args.func(args) == 0
    assert getattr(seen["cfg"], field) is expected
    # unset options keep the env's default
    assert seen["cfg"].demos == 100 and seen["cfg"].dagger_iterations == 3



def test_validation_keeps_the_best_validated_policy_not_the_last(monkeypatch):
    """The UGV seed-1 case: round 3 at 100 % validation, the final fit after
    it at 60 %: the pipeline evaluates round 3's policy; a tie in success
    goes to the lower tracking RMS, then to the later round."""
    from types import SimpleNamespace

    import training.evaluate
    from training.pipeline import _Validation

    results = iter([(0.0, 0.17), (1.0, 0.0048), (0.9, 0.03), (1.0, 0.0044), (0.6, 0.0685)])

    def fake(env_id, policy, **kw):
        s, rms = next(results)
        return SimpleNamespace(success_rate=s, tracking_rms_mean=rms, final_error_mean=rms)

    monkeypatch.setattr(training.evaluate, "evaluate", fake)

    class P:
        def __init__(self, name):
            self.name = name

        def clone(self):
            return P(self.name + "'")

    v = _Validation("TrackLeg/ArticulatedUGV-v0", 10, log=lambda *a: None)
    for r in (0, 1, 2, 3, "final"):
        v(P(f"p{r}"), {"round": r, "samples": 0})
    policy, point = v.best
    assert policy.name == "p3'" and point["round"] == 3 and point["val_success"] == 1.0
    # a tie in success and RMS: the later round
    results = iter([(1.0, 0.01), (1.0, 0.01)])
    v = _Validation("TrackLeg/ArticulatedUGV-v0", 10, log=lambda *a: None)
    v(P("a"), {"round": 1})
    v(P("b"), {"round": 2})
    assert v.best[1]["round"] == 2


def _fake(env_id, seed, succ, tv=1.0):
    return {"env_id": env_id, "seed": seed, "command": f"trackleg pipeline {env_id} --seed {seed}",
            "date": "2026-12-16 10:00 UTC", "train_seconds": 600.0,
            "evaluation": {"policy": {"success_rate": succ, "episodes": 100, "final_error_mean": 0.01,
                                      "seed": 100000},
                           "open-loop": {"success_rate": 0.5}, "tvlqr": {"success_rate": tv}}}


def test_learning_table_mean_worst_and_spread(tmp_path):
    for seed, succ in enumerate((0.97, 0.91, 0.94)):
        d = tmp_path / f"s{seed}"
        d.mkdir()
        (d / "summary.json").write_text(json.dumps(_fake("TrackLeg/WheelRamp-v0", seed, succ)))
    r = subprocess.run([sys.executable, str(ROOT / "scripts" / "learning_table.py"), str(tmp_path)],
                       capture_output=True, text=True, check=True)
    row = next(ln for ln in r.stdout.splitlines() if ln.startswith("| WheelRamp |"))
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert cells[1] == "94 % (91 %)"
    assert cells[2] == "6 pts"
    assert cells[3] == "3 x 100"
    assert cells[4] == "50 %" and cells[5] == "100 %" and cells[6] == "—"
    assert cells[8] == "10.0 min"


def test_learning_table_names_a_bad_file(tmp_path):
    bad = tmp_path / "x" / "summary.json"
    bad.parent.mkdir()
    bad.write_text("{not json")
    r = subprocess.run([sys.executable, str(ROOT / "scripts" / "learning_table.py"), str(tmp_path)],
                       capture_output=True, text=True)
    assert r.returncode == 2
    assert str(bad) in r.stderr and r.stderr.startswith("error:")


def test_learning_table_lists_rl_baselines(tmp_path):
    d = tmp_path / "TrackedEllipse-sac"
    d.mkdir()
    (d / "summary.json").write_text(json.dumps({
        "kind": "rl", "env_id": "TrackLeg/TrackedEllipse-v0", "algo": "SAC", "timesteps": 50000,
        "success_rate": 0.0, "train_seconds": 120.0, "date": "2026-12-16 10:00 UTC",
        "command": "python scripts/rl_baselines.py --out x"}))
    r = subprocess.run([sys.executable, str(ROOT / "scripts" / "learning_table.py"), str(tmp_path)],
                       capture_output=True, text=True, check=True)
    row = next(ln for ln in r.stdout.splitlines() if ln.startswith("| TrackedEllipse | SAC |"))
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert cells[2] == "50000" and cells[3] == "0 %" and cells[4] == "2.0 min"


def test_learning_table_lists_evaluation_reports_with_their_commands(tmp_path):
    """``--reports``: evaluation reports (the expert on the held-out seeds) in
    a third table, each with the command that reproduces it; a file that is not
    a report is named in one error line."""
    d = tmp_path / "s0"
    d.mkdir()
    (d / "summary.json").write_text(json.dumps(_fake("TrackLeg/WheelRamp-v0", 0, 0.97)))
    rep = {"env_id": "TrackLeg/WheelRamp-v0", "controller": "expert", "episodes": 100, "seed": 100000,
           "success_rate": 0.99, "arrived_rate": 1.0, "plan_failures": 0, "noise": 0.02,
           "expert": {"ms_median": 10.8, "ms_p95": 18.7}}
    (tmp_path / "expert.json").write_text(json.dumps(rep))
    script = [sys.executable, str(ROOT / "scripts" / "learning_table.py"), str(d), "--reports"]
    r = subprocess.run(script + [str(tmp_path / "expert.json")], capture_output=True, text=True, check=True)
    row = next(ln for ln in r.stdout.splitlines() if ln.startswith("| WheelRamp | expert"))
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert cells[1:6] == ["expert, noise 0.02", "99 %", "100 %", "100 (100000-100099)", "11 / 19"]
    assert cells[6] == "`trackleg evaluate TrackLeg/WheelRamp-v0 expert --episodes 100 --seed 100000 --noise 0.02`"
    # the noise-free expert report on the runs' held-out seeds fills their row's expert column
    (tmp_path / "free.json").write_text(json.dumps({**rep, "noise": 0.0, "episodes": 20}))
    r = subprocess.run(script + [str(tmp_path / "free.json")], capture_output=True, text=True, check=True)
    row = next(ln for ln in r.stdout.splitlines() if ln.startswith("| WheelRamp | 97 %"))
    assert [c.strip() for c in row.strip("|").split("|")][6] == "99 % (20 of 100)"
    (tmp_path / "motion.json").write_text(json.dumps({**rep, "noise_during": "motion"}))
    r = subprocess.run(script + [str(tmp_path / "motion.json")], capture_output=True, text=True, check=True)
    row = next(ln for ln in r.stdout.splitlines() if ln.startswith("| WheelRamp | expert"))
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert cells[1] == "expert, noise 0.02 during the motion"
    assert cells[6].endswith("--noise 0.02 --noise-during motion`")
    (tmp_path / "bad.json").write_text(json.dumps({"env_id": "x"}))
    r = subprocess.run(script + [str(tmp_path / "bad.json")], capture_output=True, text=True)
    assert r.returncode == 2 and "bad.json: not an evaluation report" in r.stderr
