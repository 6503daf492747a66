"""Fail before the work (issue 16, items 3 and 6 of the report).

Every subcommand, given an output path that cannot be written or an input
that does not exist, prints one ``error:`` line and exits with status 2
before it starts: nothing on stdout (no table header, no progress), no file
written, no traceback.

Tests run as root in CI, and root ignores permission bits, so a chmod'ed
directory would still be writable. The unwritable places used here are real
for root too: a path under a regular file (ENOTDIR) and a path under /proc
(no file can be created there); ``check_output_path`` probes by creating a
temporary file, not by ``os.access``.
"""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

import trackleg_cli as cli

ENV = "TrackLeg/TrackedEllipse-v0"


def _commands(parser) -> set[str]:
    sub = next(a for a in parser._actions if a.dest == "command")
    return set(sub.choices)


def _bad_out_cases(ro: str, demos_dir: str):
    """(command argv, what it would have written) for every output option."""
    return [
        ["render-robot", "tracked_ellipse", "--out", f"{ro}/r.png"],
        ["demo", "--out", f"{ro}/demo", "--steps", "robots"],
        ["simulate", "tracked_ellipse", "--out", f"{ro}/t.npz"],
        ["simulate", "tracked_ellipse", "--gif", f"{ro}/t.gif"],
        ["render", ENV, "--out", f"{ro}/x.gif"],
        ["plan", "tracked_ellipse", "--out", f"{ro}/plan"],
        ["table1", "--json", f"{ro}/t.json"],
        ["table1", "--out", f"{ro}/t"],
        ["demos", ENV, "--episodes", "1", "--out", f"{ro}/d"],
        ["train", "bc", ENV, "--demos", demos_dir, "--out", f"{ro}/p.pt"],
        ["train", "dagger", ENV, "--demos", demos_dir, "--out", f"{ro}/p.pt"],
        ["train", "dagger", ENV, "--demos", demos_dir, "--out", f"{demos_dir}/p.pt", "--save-samples",
         f"{ro}/s.npz"],
        ["train", "ppo", ENV, "--demos", demos_dir, "--out", f"{ro}/p.zip"],
        ["train", "sac", ENV, "--demos", demos_dir, "--out", f"{ro}/p.zip"],
        ["evaluate", ENV, "open-loop", "--json", f"{ro}/e.json"],
        ["evaluate", ENV, "open-loop", "--plot", f"{ro}/e.png"],
        ["evaluate", ENV, "open-loop", "--gif", f"{ro}/e.gif"],
        ["pipeline", ENV, "--out", f"{ro}/p"],
    ]


def _missing_in_cases(tmp: str):
    gone = f"{tmp}/does-not-exist"
    return [
        ["render", ENV, "--out", f"{tmp}/x.gif", "--policy", f"{gone}/actions.npy"],
        ["render", ENV, "--out", f"{tmp}/x.gif", "--reference", f"{gone}.npz"],
        ["train", "bc", ENV, "--demos", gone, "--out", f"{tmp}/p.pt"],
        ["train", "dagger", ENV, "--demos", tmp, "--init", f"{gone}.pt", "--out", f"{tmp}/p.pt"],
        ["train", "ppo", ENV, "--demos", tmp, "--bc", f"{gone}.pt", "--out", f"{tmp}/p.zip"],
        ["evaluate", ENV, f"{gone}/policy.pt"],
    ]


def _run(argv, capsys):
    rc = cli.main(argv)
    out, err = capsys.readouterr()
    return rc, out, err


def _assert_one_error_line(rc, out, err, argv, needle):
    assert rc == 2, (argv, rc, out, err)
    assert out == "", f"{argv}: work started before the check: {out!r}"
    lines = [ln for ln in err.splitlines() if ln.strip()]
    errors = [ln for ln in lines if "error:" in ln]
    assert len(errors) == 1 and errors[0].startswith("trackleg "), (argv, err)
    assert "Traceback" not in err
    assert needle in errors[0], (argv, errors[0])


def _filter(cases):
    have = _commands(cli.build_parser())
    return [c for c in cases if c[0] in have]


@pytest.fixture
def places(tmp_path):
    regular = tmp_path / "regular-file"
    regular.write_text("not a directory")
    demos = tmp_path / "demos"
    demos.mkdir()
    return {"under-a-file": str(regular / "sub"), "proc": "/proc/trackleg-no-such-dir"}, str(demos)


@pytest.mark.parametrize("where", ["under-a-file", "proc"])
def test_every_output_option_is_checked_before_the_work(places, where, capsys, tmp_path):
    roots, demos = places
    ro = roots[where]
    cases = _filter(_bad_out_cases(ro, demos))
    assert len(cases) >= 10  # the catalog, sim, env and planner commands at least
    before = sorted(os.listdir(tmp_path))
    for argv in cases:
        rc, out, err = _run(argv, capsys)
        _assert_one_error_line(rc, out, err, argv, ro)
    assert sorted(os.listdir(tmp_path)) == before  # nothing written anywhere


def test_every_missing_input_is_named_before_the_work(tmp_path, capsys):
    cases = _filter(_missing_in_cases(str(tmp_path)))
    assert cases
    for argv in cases:
        rc, out, err = _run(argv, capsys)
        _assert_one_error_line(rc, out, err, argv, "does-not-exist")
    assert sorted(p.name for p in tmp_path.iterdir()) == []


def test_output_of_the_wrong_kind(tmp_path, capsys):
    f = tmp_path / "f.txt"
    f.write_text("x")
    cases = _filter([["demos", ENV, "--episodes", "1", "--out", str(f)],
                     ["plan", "tracked_ellipse", "--out", str(f)],
                     ["simulate", "tracked_ellipse", "--out", str(tmp_path)]])
    for argv in cases:
        rc, out, err = _run(argv, capsys)
        _assert_one_error_line(rc, out, err, argv, str(f) if argv[-1] == str(f) else str(tmp_path))


@pytest.mark.parametrize("argv, needle", [
    (["simulate", "tracked_ellipse", "--param", "mass=abc"], "mass='abc'"),
    (["simulate", "tracked_ellipse", "--param", "drive_limit=nan"], "drive_limit=nan"),
    (["simulate", "tracked_ellipse", "--friction", "nan"], "--friction nan"),
    (["plan", "tracked_ellipse", "--set", "distance=abc"], "distance='abc'"),
    (["plan", "tracked_ellipse", "--set", "distance=nan"], "distance=nan"),
    (["plan", "tracked_ellipse", "--nodes", "100000000"], "nodes=100000000"),
    (["table1", "--nodes-scale", "inf"], "--nodes-scale inf"),
])
def test_bad_values_give_one_error_line(argv, needle, capsys):
    rc, out, err = _run(argv, capsys)
    _assert_one_error_line(rc, out, err, argv, needle)


def test_the_installed_entry_point_prints_no_traceback(tmp_path):
    """The real process: stderr is the one error line, exit status 2."""
    regular = tmp_path / "file"
    regular.write_text("x")
    p = subprocess.run([sys.executable, "-c", "import sys; from trackleg_cli import main; sys.exit(main())",
                        "table1", "--json", str(regular / "t.json")], capture_output=True, text=True,
                       timeout=300, check=False)
    assert p.returncode == 2
    assert p.stdout == ""
    assert p.stderr.strip().count("\n") == 0 and "trackleg table1: error:" in p.stderr
    assert str(regular) in p.stderr


def test_check_output_path_accepts_what_can_be_written(tmp_path):
    assert cli.check_output_path(tmp_path / "new" / "deeper" / "x.json") == tmp_path / "new" / "deeper" / "x.json"
    assert not (tmp_path / "new").exists()  # the check creates nothing
    (tmp_path / "d").mkdir()
    cli.check_output_path(tmp_path / "d", "dir")
    (tmp_path / "e.json").write_text("{}")
    cli.check_output_path(tmp_path / "e.json")
    assert (tmp_path / "e.json").read_text() == "{}"  # not truncated
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d", "e.json"]
