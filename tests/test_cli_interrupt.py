"""A Ctrl-C is exit status 130, also when it surfaces wrapped.

An interrupt that lands inside a C extension's conversion (CasADi's
``DM.__array__``, as in a demo run's TVLQR) comes out as ``SystemError: ...
returned a result with an exception set`` caused by the KeyboardInterrupt;
the command reported it as an error (exit 2) instead of an interruption.
"""

from __future__ import annotations

import argparse

import pytest

import trackleg_cli


def _parser_raising(exc):
    def run(args):
        raise exc

    def build():
        p = argparse.ArgumentParser(prog="trackleg")
        sub = p.add_subparsers(dest="command")
        sp = sub.add_parser("demos")
        sp.set_defaults(func=run)
        return p

    return build


def _wrapped_interrupt() -> SystemError:
    try:
        try:
            raise KeyboardInterrupt
        except KeyboardInterrupt as ki:
            raise SystemError("<function DM.__array__> returned a result with an exception set") from ki
    except SystemError as e:
        return e


@pytest.mark.parametrize("exc, rc, text", [
    (KeyboardInterrupt(), 130, "interrupted"),
    (_wrapped_interrupt(), 130, "interrupted"),
    (RuntimeError("solver broke"), 2, "solver broke"),
])
def test_interrupts_exit_130_errors_exit_2(monkeypatch, capsys, exc, rc, text):
    monkeypatch.setattr(trackleg_cli, "build_parser", _parser_raising(exc))
    monkeypatch.setattr(trackleg_cli, "check_arguments", lambda args: None)
    assert trackleg_cli.main(["demos"]) == rc
    err = capsys.readouterr().err
    assert err.startswith("trackleg demos: error: ") and text in err


def test_an_interrupt_that_casadi_turns_into_an_error_is_an_interrupt():
    """A Ctrl-C inside ``interruptible()`` that the wrapped call reports as its
    own error (CasADi raises a RuntimeError, or a failed status) comes out as
    KeyboardInterrupt, not as the error a fallback would take for a solver
    failure; an error without an interrupt stays that error."""
    import os
    import signal
    import time

    from trackleg_gym.errors import interruptible

    with pytest.raises(KeyboardInterrupt):
        with interruptible():
            try:
                os.kill(os.getpid(), signal.SIGINT)
                time.sleep(1.0)
            except KeyboardInterrupt:
                raise RuntimeError("Error in Function::call: interrupted") from None
    with pytest.raises(RuntimeError, match="solver"):
        with interruptible():
            raise RuntimeError("solver failed")
