"""The small things a user trips on (issue 15, item 8), each shown to work.

* every argument of every subcommand has a help text and every subcommand a
  description;
* the ``simulate`` help example drives the wheel up the ramp;
* plan plots have a centre-x line (the tracked ellipse's ``beta - s``) and GIF
  frames an ``x = ... m`` readout;
* ``plan --gif`` without ``--out`` is an error, not silently ignored;
* PNG and GIF files get the mode the umask gives, not mkstemp's 0600;
* ``render --policy`` of a tracking policy without ``--reference`` says to
  pass ``--reference``;
* Gymnasium's ``RecordVideo`` works (moviepy is in the ``render`` extra).
"""

from __future__ import annotations

import argparse
import os
import re
import shlex
import stat
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import trackleg_gym  # noqa: F401
from trackleg_cli import build_parser, main
from trackleg_gym import render, robots

ROOT = Path(__file__).resolve().parents[1]


def _walk(p: argparse.ArgumentParser, path: str) -> list[str]:
    missing = []
    for a in p._actions:
        if isinstance(a, argparse._HelpAction):
            continue
        if isinstance(a, argparse._SubParsersAction):
            for name, sp in a.choices.items():
                if not sp.description:
                    missing.append(f"{path} {name}: no description")
                missing += _walk(sp, f"{path} {name}")
            continue
        if not a.help:
            missing.append(f"{path} {'/'.join(a.option_strings) or a.dest}")
    return missing


def test_every_argument_has_a_help_text_and_every_command_a_description():
    assert _walk(build_parser(), "trackleg") == []


def _subparser(name: str) -> argparse.ArgumentParser:
    p = build_parser()
    sub = next(a for a in p._actions if isinstance(a, argparse._SubParsersAction))
    return sub.choices[name]


def test_the_simulate_example_drives_the_wheel_up_the_ramp(tmp_path):
    text = _subparser("simulate").description
    line = next(ln for ln in text.splitlines() if "wheel_ramp" in ln and "const:" in ln)
    argv = shlex.split(line.strip())[1:]  # drop "trackleg"
    if "--gif" in argv:  # the animation is not what is checked here
        i = argv.index("--gif")
        del argv[i:i + 2]
    out = tmp_path / "up.npz"
    assert main(argv + ["--out", str(out)]) == 0
    z = np.load(out)
    q, names = z["q"], [str(n) for n in z["coordinates"]]
    y = q[:, names.index("y")]
    assert y[-1] > y[0] + 0.5, f"the example's wheel went from y {y[0]:.2f} to {y[-1]:.2f} m"


def test_plan_plots_have_a_centre_x_line_and_gifs_an_x_readout(tmp_path, monkeypatch):
    from planners import solve, tasks
    from planners.cli import write_outputs

    seen: dict[str, list] = {"series": [], "lines": []}
    real_series, real_lines = render.position_series, render.frame_lines

    def series(*a, **k):
        out = real_series(*a, **k)
        seen["series"].append(out)
        return out

    def lines(*a, **k):
        out = real_lines(*a, **k)
        seen["lines"].append(out)
        return out

    monkeypatch.setattr(render, "position_series", series)
    monkeypatch.setattr(render, "frame_lines", lines)
    res = solve(tasks.get("tracked_ellipse"), nodes=31)
    assert res.success
    write_outputs(res, tmp_path, gif=True)
    (labels_values,) = seen["series"]
    d = dict(labels_values)
    assert "centre x (CoM)" in d
    robot = robots.load("tracked_ellipse")
    x = np.array([robot.com(q)[0] for q in res.q])
    np.testing.assert_allclose(d["centre x (CoM)"], x)
    assert x[-1] - x[0] > 1.0  # the distance travelled shows in that line
    assert seen["lines"] and all(re.search(r"x = -?\d+\.\d\d m", ln[0]) for ln in seen["lines"])
    last = seen["lines"][-1][0]
    assert f"x = {x[-1]:.2f} m" in last


def test_plan_gif_without_out_is_an_error(capsys):
    assert main(["plan", "tracked_ellipse", "--gif"]) == 2
    err = capsys.readouterr().err
    assert "--gif needs --out" in err


@pytest.mark.parametrize("mask", [0o022, 0o077, 0o002])
def test_png_and_gif_modes_follow_the_umask(tmp_path, mask):
    from trackleg_gym.envs.cli import run_render

    robot = robots.load("tracked_ellipse")
    q0, _ = robot.default_state()
    old = os.umask(mask)
    try:
        png = render.save_png(robot, q0, tmp_path / "a.png", width=64, height=36)
        gif = render.save_gif(robot, np.stack([q0, q0]), tmp_path / "a.gif", width=64, height=36)
        run_render("TrackLeg/TrackedEllipse-v0", "zero", tmp_path / "r.gif", steps=2, width=64, height=36)
    finally:
        os.umask(old)
    want = 0o666 & ~mask
    for p in (png, gif, tmp_path / "r.gif"):
        assert stat.S_IMODE(p.stat().st_mode) == want, (p, oct(stat.S_IMODE(p.stat().st_mode)), oct(want))


def test_render_of_a_tracking_policy_without_reference_says_to_pass_it(tmp_path):
    pytest.importorskip("torch")
    from trackleg_gym.envs.cli import run_render
    from training.cli import register_policy_loader
    from training.policy import MLPConfig, Policy

    register_policy_loader()  # the trackleg command does it; envs does not import training

    env = gym.make("TrackLeg/TrackedEllipse-v0", tracking=True)
    pol = Policy(MLPConfig(env.observation_space.shape[0], 1, (8,), "tanh", "tanh"),
                 env_id="TrackLeg/TrackedEllipse-v0", env_kwargs={"tracking": True})
    path = pol.save(tmp_path / "p.pt")
    with pytest.raises(ValueError, match="pass --reference"):
        run_render("TrackLeg/TrackedEllipse-v0", str(path), tmp_path / "x.gif", steps=2)


def test_record_video_works(tmp_path):
    pytest.importorskip("moviepy")
    from gymnasium.wrappers import RecordVideo

    env = RecordVideo(gym.make("TrackLeg/TrackedEllipse-v0", render_mode="rgb_array", width=64, height=48),
                      str(tmp_path), episode_trigger=lambda i: True, disable_logger=True)
    env.reset(seed=0)
    for _ in range(5):
        env.step(env.action_space.sample())
    env.close()
    vids = list(tmp_path.glob("*.mp4"))
    assert vids and vids[0].stat().st_size > 0
    tomllib = pytest.importorskip("tomllib")
    extras = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["optional-dependencies"]
    assert any(r.startswith("moviepy") for r in extras["render"])
