"""C source of a batch kernel that evaluates an SX function on W states at
once (SIMD lanes).

CasADi's generated C evaluates one state per call; a batch then loops over
states and the compiler cannot vectorize across them. Here the function's
algorithm (``Function.instruction_id`` / ``instruction_input`` /
``instruction_output`` / ``instruction_constant``) is walked once and every
scalar operation is emitted as one operation on a GCC vector of ``W`` doubles
(struct-of-arrays: lane ``l`` holds state ``l`` of a block), so ``W`` states
advance per instruction. Arithmetic (+, -, *, /, sqrt) is IEEE in every lane
and, with ``-ffp-contract=off`` (no fused multiply-add), gives the same bits
as the scalar path. Sine and cosine (a quarter of the scalar step's time
although one instruction in a hundred) come from glibc's vector math library
(libmvec, ``TL_VMATH`` with AVX2 and 4 lanes or AVX-512 and 8), within a few
ulp of the scalar ``sin``/``cos``: a control step then agrees with the scalar
path to about 1e-13 relative (tests/test_sim_lanes.py checks <= 1e-12).
Without it they, and the other transcendental operations, call the C library
lane by lane (bit-equal results; a sine and a cosine of one value share one
``sincos`` call).

The kernel ``tl_lanes(n, X, Y, nthreads)`` takes and returns row-major
(n, nx) / (n, ny) arrays like the scalar batch driver of
:mod:`trackleg_gym.sim.compiled`; a last partial block repeats its first row
in the unused lanes.
"""

from __future__ import annotations

import math
import subprocess
from pathlib import Path

import casadi as ca

__all__ = ["FAST_FLAGS", "LANE_FLAGS", "compile_lanes", "lane_source"]

LANE_FLAGS = ("-O2", "-ffp-contract=off", "-fno-math-errno")
"""Compiler flags of the lane kernel (no contraction: + - * / sqrt give the scalar path's bits)."""
FAST_FLAGS = ("-march=native", "-DTL_VMATH")
"""Tried first: the machine's vector instructions and glibc's vector sin/cos."""


def compile_lanes(cc: str, src: Path, out: Path) -> list[str]:
    """Compile a :func:`lane_source` file into a shared library: first with
    :data:`FAST_FLAGS` and libmvec, else (no such flag or library) generic.

    Returns:
        the command that succeeded.

    Raises:
        RuntimeError: neither compiled.
    """
    base = [cc, *LANE_FLAGS, "-fPIC", "-shared", "-fopenmp", str(src), "-o", str(out)]
    err = ""
    for cmd in ([*base[:1], *FAST_FLAGS, *base[1:], "-lmvec", "-lm"], [*base, "-lm"]):
        p = subprocess.run(cmd, capture_output=True, text=True, check=False)
        if p.returncode == 0:
            return cmd
        err = p.stderr[-2000:]
    raise RuntimeError(f"compiling the lane kernel failed: {' '.join(base)}\n{err}")

_BIN = {
    ca.OP_ADD: "({a} + {b})",
    ca.OP_SUB: "({a} - {b})",
    ca.OP_MUL: "({a} * {b})",
    ca.OP_DIV: "({a} / {b})",
}
_UN = {
    ca.OP_NEG: "(-{a})",
    ca.OP_SQ: "({a} * {a})",
    ca.OP_TWICE: "({a} + {a})",
    ca.OP_ASSIGN: "{a}",
}
# lane by lane through the C library (names as in CasADi's generated code)
_LANE_UN = {
    ca.OP_SQRT: "sqrt", ca.OP_SIN: "sin", ca.OP_COS: "cos", ca.OP_TAN: "tan",
    ca.OP_ASIN: "asin", ca.OP_ACOS: "acos", ca.OP_ATAN: "atan", ca.OP_EXP: "exp",
    ca.OP_LOG: "log", ca.OP_FABS: "fabs", ca.OP_FLOOR: "floor", ca.OP_CEIL: "ceil",
    ca.OP_SINH: "sinh", ca.OP_COSH: "cosh", ca.OP_TANH: "tanh", ca.OP_ERF: "erf",
}
_LANE_BIN = {
    ca.OP_FMAX: "fmax", ca.OP_FMIN: "fmin", ca.OP_ATAN2: "atan2", ca.OP_POW: "pow",
    ca.OP_CONSTPOW: "pow", ca.OP_FMOD: "fmod", ca.OP_COPYSIGN: "copysign",
}
# lane by lane, C expressions (CasADi semantics)
_LANE_EXPR = {
    ca.OP_INV: "1.0 / {a}",
    ca.OP_SIGN: "({a} > 0 ? 1.0 : ({a} < 0 ? -1.0 : {a}))",
    ca.OP_NOT: "(double)(!{a})",
}
_LANE_EXPR2 = {
    ca.OP_LT: "(double)({a} < {b})", ca.OP_LE: "(double)({a} <= {b})",
    ca.OP_EQ: "(double)({a} == {b})", ca.OP_NE: "(double)({a} != {b})",
    ca.OP_AND: "(double)({a} && {b})", ca.OP_OR: "(double)({a} || {b})",
    ca.OP_IF_ELSE_ZERO: "({a} ? {b} : 0.0)",
}


def _const(c: float) -> str:
    if math.isnan(c):
        return "(0.0 / 0.0)"
    if c in (float("inf"), float("-inf")):
        return "(1.0 / 0.0)" if c > 0 else "(-1.0 / 0.0)"
    return float(c).hex()


def _sincos_pairs(fun: ca.Function) -> dict[int, int]:
    """Instruction pairs (first -> second) that take the sine and the cosine
    of the same work-vector value (no write to the argument in between)."""
    version: dict[int, int] = {}
    seen: dict[tuple[int, int, int], int] = {}
    pairs: dict[int, int] = {}
    for k in range(fun.n_instructions()):
        op = fun.instruction_id(k)
        if op in (ca.OP_SIN, ca.OP_COS):
            a = fun.instruction_input(k)[0]
            key = (a, version.get(a, 0))
            other = seen.pop((*key, ca.OP_COS if op == ca.OP_SIN else ca.OP_SIN), None)
            if other is not None and other not in pairs:
                pairs[other] = k
            else:
                seen[(*key, op)] = k
        if op != ca.OP_OUTPUT:
            for w in fun.instruction_output(k)[:1]:
                version[w] = version.get(w, 0) + 1
    return pairs


def lane_source(fun: ca.Function, width: int, name: str = "tl_lanes", parallel_min_rows: int = 256,
                chunk: int = 2000) -> str:
    """C source of ``name(n, X, Y, nthreads)`` (see the module docstring).

    Args:
        fun: an SX function with one dense input (nx) and one dense output
            (ny); an MX function is expanded first.
        width: lanes per vector (W), e.g. 4 (AVX2) or 8 (AVX-512).
        name: the exported symbol.
        chunk: instructions per generated C function.
        parallel_min_rows: batches of at least this many rows run on
            ``nthreads`` OpenMP threads.

    Raises:
        ValueError: more than one input or output, or an operation this
            emitter does not know.
    """
    if fun.n_in() != 1 or fun.n_out() != 1:
        raise ValueError(f"lane_source needs one input and one output; {fun.name()} has "
                         f"{fun.n_in()} and {fun.n_out()}")
    if not fun.is_a("SXFunction"):
        fun = fun.expand()
    nx = fun.nnz_in(0)
    if fun.sparsity_in(0).nnz() != fun.numel_in(0):
        raise ValueError("lane_source needs a dense input")
    sp_out = fun.sparsity_out(0)
    out_rows = sp_out.row()  # nonzero k of the output is element out_rows[k] (column vector)
    if sp_out.size2() != 1:
        raise ValueError("lane_source needs a column-vector output")
    ny_full = sp_out.size1()
    W = int(width)
    lines: list[str] = []
    emit = lines.append
    nw = fun.sz_w()
    pairs = _sincos_pairs(fun)
    pair_var: dict[int, str] = {}  # instruction -> slot holding its (already computed) value
    nslot = nw  # sincos results go to extra slots of the work array, after CasADi's
    for k in range(fun.n_instructions()):
        op = fun.instruction_id(k)
        o = fun.instruction_output(k)
        i = fun.instruction_input(k)
        r = f"w[{o[0]}]" if o else ""
        a = f"w[{i[0]}]" if i else ""
        if k in pair_var:
            emit(f"{r} = {pair_var.pop(k)};")
        elif k in pairs:  # sin and cos of one argument: one sincos call
            s_, c_ = f"w[{nslot}]", f"w[{nslot + 1}]"
            nslot += 2
            emit(f"TL_SINCOS({a}, {s_}, {c_});")
            emit(f"{r} = {s_ if op == ca.OP_SIN else c_};")
            pair_var[pairs[k]] = c_ if op == ca.OP_SIN else s_
        elif op == ca.OP_INPUT:
            emit(f"{r} = x[{i[1]}];")
        elif op == ca.OP_OUTPUT:
            emit(f"y[{out_rows[o[1]]}] = {a};")
        elif op == ca.OP_CONST:
            emit(f"{r} = tl_splat({_const(fun.instruction_constant(k))});")
        elif op == ca.OP_PARAMETER:
            raise ValueError("lane_source: free parameters are not supported")
        elif op in _BIN:
            emit(f"{r} = {_BIN[op].format(a=a, b=f'w[{i[1]}]')};")
        elif op in _UN:
            emit(f"{r} = {_UN[op].format(a=a)};")
        elif op in (ca.OP_SIN, ca.OP_COS):
            emit(f"{r} = TL_{'SIN' if op == ca.OP_SIN else 'COS'}({a});")
        elif op in _LANE_UN:
            emit(f"TL_LANE1({r}, {_LANE_UN[op]}, {a});")
        elif op in _LANE_BIN:
            emit(f"TL_LANE2({r}, {_LANE_BIN[op]}, {a}, w[{i[1]}]);")
        elif op in _LANE_EXPR:
            e = _LANE_EXPR[op].format(a=f"{a}[l]")
            emit(f"for (int l = 0; l < TL_W; ++l) t[l] = {e}; {r} = t;")
        elif op in _LANE_EXPR2:
            e = _LANE_EXPR2[op].format(a=f"{a}[l]", b=f"w[{i[1]}][l]")
            emit(f"for (int l = 0; l < TL_W; ++l) t[l] = {e}; {r} = t;")
        else:
            raise ValueError(f"lane_source: operation {op} of {fun.name()} is not supported")
    # the body in chunks of functions on a shared work array: gcc's optimizer
    # time grows faster than linearly with a function's size
    chunks = [lines[c : c + chunk] for c in range(0, len(lines), chunk)] or [[]]
    funcs = []
    for c, part in enumerate(chunks):
        body = "\n".join("  " + ln for ln in part)
        funcs.append(f"static __attribute__((noinline)) void {name}_part{c}"
                     f"(const tl_v* restrict x, tl_v* restrict y, tl_v* restrict w) {{\n"
                     f"  tl_v t;\n  (void)t; (void)x; (void)y;\n{body}\n}}")
    calls = " ".join(f"{name}_part{c}(x, y, w);" for c in range(len(chunks)))
    src_funcs = "\n".join(funcs)
    return f"""
/* ---- trackleg lane kernel ({W} lanes) ---- */
#define _GNU_SOURCE
#include <math.h>
#include <string.h>
#define TL_W {W}
#define TL_NX {nx}
#define TL_NY {ny_full}
#define TL_NW {max(nslot, 1)}
typedef double tl_v __attribute__((vector_size({8 * W})));
static inline tl_v tl_splat(double c) {{ tl_v r; for (int l = 0; l < TL_W; ++l) r[l] = c; return r; }}
#define TL_LANE1(r, f, a) do {{ for (int l = 0; l < TL_W; ++l) t[l] = f((a)[l]); (r) = t; }} while (0)
#define TL_LANE2(r, f, a, b) do {{ for (int l = 0; l < TL_W; ++l) t[l] = f((a)[l], (b)[l]); (r) = t; }} while (0)
#if defined(TL_VMATH) && TL_W == 4 && defined(__AVX2__)
/* glibc's vector math (libmvec, AVX2): a few ulp from the scalar sin/cos */
extern tl_v _ZGVdN4v_sin(tl_v);
extern tl_v _ZGVdN4v_cos(tl_v);
#define TL_SIN(a) _ZGVdN4v_sin(a)
#define TL_COS(a) _ZGVdN4v_cos(a)
#define TL_SINCOS(a, s, c) do {{ (s) = _ZGVdN4v_sin(a); (c) = _ZGVdN4v_cos(a); }} while (0)
#elif defined(TL_VMATH) && TL_W == 8 && defined(__AVX512F__)
extern tl_v _ZGVeN8v_sin(tl_v);
extern tl_v _ZGVeN8v_cos(tl_v);
#define TL_SIN(a) _ZGVeN8v_sin(a)
#define TL_COS(a) _ZGVeN8v_cos(a)
#define TL_SINCOS(a, s, c) do {{ (s) = _ZGVeN8v_sin(a); (c) = _ZGVeN8v_cos(a); }} while (0)
#else
static inline tl_v tl_sin(tl_v a) {{ tl_v r; for (int l = 0; l < TL_W; ++l) r[l] = sin(a[l]); return r; }}
static inline tl_v tl_cos(tl_v a) {{ tl_v r; for (int l = 0; l < TL_W; ++l) r[l] = cos(a[l]); return r; }}
#define TL_SIN(a) tl_sin(a)
#define TL_COS(a) tl_cos(a)
#define TL_SINCOS(a, s, c) do {{ for (int l = 0; l < TL_W; ++l) sincos((a)[l], &(s)[l], &(c)[l]); }} while (0)
#endif
{src_funcs}
int {name}(long long n, const double* X, double* Y, int nthreads) {{
  long long nb = (n + TL_W - 1) / TL_W, b;
#pragma omp parallel for num_threads(nthreads) schedule(static) if(n >= {parallel_min_rows} && nthreads > 1)
  for (b = 0; b < nb; ++b) {{
    tl_v x[TL_NX], y[TL_NY], w[TL_NW];
    long long r0 = b * TL_W;
    int m = (n - r0 < TL_W) ? (int)(n - r0) : TL_W;
    for (int l = 0; l < TL_W; ++l) {{
      const double* xr = X + (r0 + (l < m ? l : 0)) * TL_NX;
      for (int j = 0; j < TL_NX; ++j) x[j][l] = xr[j];
    }}
    memset(y, 0, sizeof(y));
    {calls}
    for (int l = 0; l < m; ++l) {{
      double* yr = Y + (r0 + l) * TL_NY;
      for (int j = 0; j < TL_NY; ++j) yr[j] = y[j][l];
    }}
  }}
  return 0;
}}
"""
