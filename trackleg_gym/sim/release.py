"""When a held contact may let go: the free-flight gap acceleration.

A contact whose normal force turns tensile is released at once if the
release is consistent: in the mode without it, the contact moves away from
its feature. No-slip contacts can be inconsistent (cf. Painleve): released,
the contact would sink back at once; the simulator then holds it, tensile,
and lets it go at the instant release becomes consistent. At a held contact
the gap ``g`` to the released feature and its rate are zero, so the quantity
that decides consistency is the gap acceleration in free flight,

    g'' = J_g(q) qdd_free(q, v, u) + (d/dq (J_g(q) v)) v,

with ``qdd_free`` the forward dynamics of the mode without the contact (its
KKT solve, eq. 1-3) at the held state entered into that mode. The instant
where ``g''`` turns from negative to non-negative along the held trajectory
is located by the same root search as a touch-down (the simulator's Illinois
search on one-sub-step calls), on the event value ``-g''``.

:func:`build_release_function` builds ``[q, v, u] -> g''`` of one (free
mode, contact, feature) as one flat CasADi function for
:func:`trackleg_gym.sim.compiled.compile_function`.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import casadi as ca

from .events import EventSet
from .integrator import build_enter_function, stage_function

__all__ = ["RELEASE_TOL", "build_release_function", "source_hash"]

RELEASE_TOL = 1e-8
"""Release fires once the free-flight gap acceleration exceeds this (m/s^2,
or rad/s^2 for an angular gap): the event value ``-g''`` < ``-RELEASE_TOL``."""

_HASH: str | None = None


def source_hash() -> str:
    """Hash of this module's source (part of the compiled function's key)."""
    global _HASH
    if _HASH is None:
        _HASH = hashlib.sha256(Path(__file__).read_bytes()).hexdigest()[:16]
    return _HASH


def build_release_function(events: EventSet, col: int) -> ca.Function:
    """``tl_release([q; v; u]) -> [g'']``: the free-flight acceleration of the
    gap of touch-down event ``col`` of ``events`` (an event set of the mode
    *without* the contact), at the state entered into that mode.

    Args:
        events: the free mode's event set (``events.dyn`` its dynamics).
        col: a touch-down column of ``events`` (its gap depends on q only).

    Raises:
        ValueError: ``col`` is not a touch-down column.
    """
    dyn = events.dyn
    sp = events.specs[col]
    if sp.kind != "touch-down":
        raise ValueError(f"event column {col} is a {sp.kind!r} event; expected a touch-down gap")
    r = dyn.robot
    n, nu = r.nq, r.nu
    q, v = r.symbols
    lam = ca.SX.sym("lam", dyn.nc)
    gap = events.g(q, v, lam)[col]
    if ca.depends_on(gap, ca.vertcat(v, lam)):  # internal invariant: a touch-down gap is g(q)
        raise RuntimeError(f"touch-down gap of column {col} depends on v or lam")
    Jg = ca.jacobian(gap, q)
    gd = ca.mtimes(Jg, v)
    qdd = ca.SX.sym("qdd", n)
    gdd = ca.mtimes(Jg, qdd) + ca.mtimes(ca.jacobian(gd, q), v)
    gdd_fun = ca.Function("tl_gdd", [q, v, qdd], [gdd])
    x = ca.SX.sym("x", 2 * n + nu)
    ent = build_enter_function(dyn, events)(x[: 2 * n])
    q1, v1 = ent[:n], ent[n : 2 * n]
    a, _ = stage_function(dyn)(q1, v1, x[2 * n :])
    return ca.Function("tl_release", [x], [ca.densify(gdd_fun(q1, v1, a))])
