"""Option values that are words, not paths, pass the command line's input
checks (``train ppo --init bc`` used to be refused as a missing file), while
a missing policy file is still refused before the work."""

from __future__ import annotations

import pytest


@pytest.mark.parametrize("word", ["bc", "residual", "none"])
def test_train_ppo_init_words_are_not_paths(word):
    from trackleg_cli import build_parser, check_arguments

    args = build_parser().parse_args(["train", "ppo", "TrackLeg/TrackedEllipse-v0", "--out", "/tmp/x.pt",
                                      "--init", word])
    check_arguments(args)  # no CommandError


def test_a_missing_dagger_init_file_is_refused():
    from trackleg_cli import CommandError, build_parser, check_arguments

    args = build_parser().parse_args(["train", "dagger", "TrackLeg/TrackedEllipse-v0", "--demos", "/tmp",
                                      "--out", "/tmp/x.pt", "--init", "/nonexistent/bc.pt"])
    with pytest.raises(CommandError, match="/nonexistent/bc.pt"):
        check_arguments(args)


def test_the_command_line_is_built_without_torch():
    """``trackleg`` builds every subcommand's parser, and an evaluation
    resolves the expert or a baseline, without importing torch or
    stable-baselines3 (1.5-2 s of start-up on this machine): they load when a
    command trains, evaluates a policy or reads one."""
    import subprocess
    import sys

    code = ("import sys, trackleg_cli; trackleg_cli.build_parser(); "
            "from training.evaluate import resolve_controller; resolve_controller('expert'); "
            "resolve_controller('tvlqr'); "
            "print(sorted(m for m in ('torch', 'stable_baselines3') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"
