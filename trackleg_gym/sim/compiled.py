"""Compiled evaluation of a flat ``y = f(x)`` CasADi function, single or batched.

Backends:

``"c"``
    CasADi generates C for the function; gcc compiles it once into a shared
    library with a batch driver (OpenMP over rows), cached on disk under
    ``$TRACKLEG_CACHE_DIR`` (default ``$XDG_CACHE_HOME/trackleg_gym/sim`` or
    ``~/.cache/trackleg_gym/sim``) and keyed by a hash of everything the code
    depends on (compiler flags: ``$TRACKLEG_CFLAGS``, default ``-O1``, which
    compiles about twice as fast as ``-O2`` for a few per cent of speed); it is
    called through :mod:`ctypes` with preallocated buffers (a few microseconds
    of overhead per call).
``"casadi"``
    the :class:`casadi.Function` itself (no compiler needed; slower per call);
    the batch uses ``Function.map``.

Batches of at least :data:`PARALLEL_MIN_ROWS` rows are split over OpenMP
threads (``$TRACKLEG_THREADS``, default the number of cores, at most 8).

Batches of at least :data:`LANE_MIN_ROWS` rows (``"c"`` backend) run on a
second library built on first use: the lane kernel of
:mod:`trackleg_gym.sim.lanes`, which evaluates ``$TRACKLEG_LANES`` states
(default 8 where the CPU has AVX-512, else 4; 0 disables it) per SIMD instruction, compiled with
:data:`~trackleg_gym.sim.lanes.LANE_FLAGS` plus ``-march=native`` and glibc's
vector sin/cos where available; its results agree with the scalar
library's to about 1e-13 relative (bit for bit without the vector sin/cos).

``"auto"`` picks ``"c"`` when a C compiler is found and compiling succeeds,
else ``"casadi"`` (with one :class:`~trackleg_gym.errors.DegradedWarning` per
process and reason).

Compiled on demand (``"auto"`` with ``$TRACKLEG_COMPILE_AFTER`` > 0; by
default every function is compiled at once): a function whose library is in
the cache is loaded at once; one that is not runs on the CasADi virtual machine (bit for
bit the same results as its generated C) until it has evaluated
:data:`COMPILE_AFTER` inputs, and is compiled only then, in place (or when
it is made a second time in the process, or its graph was dropped twice:
:data:`PENDING_GRAPHS`). A robot
with many contact modes (the articulated UGV) reaches hundreds of mode
entries, release probes and wedge steps that a run uses a few times each; a
compile costs 0.3-1 s, the virtual machine 30-100 us per call more than the C,
so compiling those would cost more than it saves. A batch of at least
:data:`LANE_MIN_ROWS` rows compiles the function at once: such batches run on
the lane kernel, whose results differ from the scalar C in the last bits, so
a run takes the same path on an empty cache as on a full one and its results
do not depend on what the cache held. ``backend="c"`` compiles at once.

Each cached library has a manifest (size and SHA-256) written atomically
beside it; a library is loaded only from bytes that match it (an older file
with no manifest is loaded in a child process first), and a damaged one is
rebuilt with one :class:`~trackleg_gym.errors.CacheWarning` naming the file.
"""

from __future__ import annotations

import _ctypes
import contextlib
import ctypes
import functools
import hashlib
import json
import os
import platform
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import warnings
import weakref
from collections import OrderedDict
from collections.abc import Callable
from pathlib import Path

import casadi as ca
import numpy as np

from ..errors import CacheWarning, DegradedWarning, interruptible

__all__ = ["BACKENDS", "LANE_MIN_ROWS", "CompiledFunction", "cache_dir", "compile_function"]

BACKENDS = ("auto", "c", "casadi")
PARALLEL_MIN_ROWS = 256
"""Batches of at least this many rows run on several OpenMP threads."""
LANE_MIN_ROWS = 16
"""Batches of at least this many rows use the SIMD lane kernel (built on first use)."""


def _count_setting(name: str, default: int) -> int:
    env = os.environ.get(name)
    if env is None or env == "":
        return default
    try:
        n = int(env)
    except ValueError:
        n = -1
    if n < 0:
        raise ValueError(f"{name} = {env!r} is not accepted: need an integer >= 0 (0: compile at once)")
    return n


COMPILE_AFTER = _count_setting("TRACKLEG_COMPILE_AFTER", 0)
"""Inputs (a call: one; a batch below :data:`LANE_MIN_ROWS` rows: its rows;
a larger batch: all of them) a function of the ``"auto"`` backend whose
library is not in the cache evaluates on the CasADi virtual machine before it
is compiled (``$TRACKLEG_COMPILE_AFTER``; default 0: compiled at once). 256
suits short runs on an empty cache (the UGV's first 2000 steps 1.5x faster):
the virtual machine then costs a function at most ~25 ms more than its C
would, against 0.3-1 s for compiling it. It is not the default because the
cache then fills over several runs instead of one, and a long run or a
benchmark keeps meeting compiles for longer (docs/reliability.md)."""

PENDING_GRAPHS = 8
"""Functions waiting to be compiled keep their CasADi graph (~0.15-0.2 MB
each for the UGV's mode functions) for the virtual machine; at most this
many do, the most recently used ones: the graph of another is dropped and
made again (10-30 ms) if the function is used again; used again after its
graph was dropped twice, it is compiled. A long run of a robot with many
contact modes meets hundreds of rarely used functions: holding every graph
grew the UGV's memory by 45 MB in 300k random-action steps, and 32 graphs
left its 1e6-step plateau ~7 MB above compiling everything at once."""
_GRAPHS: OrderedDict[int, weakref.ref] = OrderedDict()  # the functions that hold a graph, least recent first
_DROPS: dict[str, int] = {}  # graphs dropped per library name (PENDING_GRAPHS)
_USES: dict[str, int] = {}
"""Inputs evaluated so far by the functions waiting to be compiled, per
library name (a few bytes per function a process has met). A function made
again in the same process (its mode step evicted from the bounded cache and
made again) is compiled at once: it came back, and making its graph at each
return grew a 1e6-step UGV soak's memory by 20 MB."""

# idle OpenMP workers sleep instead of spinning: spinning threads on a busy
# machine (other processes, or a vector env in several processes) can slow a
# batch down a hundredfold. Read when the first compiled library loads libgomp.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
_LOCK = threading.Lock()
_DRIVER = r"""
/* ---- trackleg batch driver ---- */
#define TL_NX {nx}
#define TL_NY {ny}
#define TL_SZ_ARG {sz_arg}
#define TL_SZ_RES {sz_res}
#define TL_SZ_IW {sz_iw}
#define TL_SZ_W {sz_w}
CASADI_SYMBOL_EXPORT int tl_dims(long long* d) {{ d[0] = TL_NX; d[1] = TL_NY; return 0; }}
CASADI_SYMBOL_EXPORT int tl_eval(const double* x, double* y) {{
  const casadi_real* arg[TL_SZ_ARG + 1]; casadi_real* res[TL_SZ_RES + 1];
  casadi_int iw[TL_SZ_IW + 1]; casadi_real w[TL_SZ_W + 1];
  arg[0] = x; res[0] = y;
  return {name}(arg, res, iw, w, 0);
}}
CASADI_SYMBOL_EXPORT int tl_batch(long long n, const double* X, double* Y, int nthreads) {{
  int fail = 0;
  long long i;
#pragma omp parallel for num_threads(nthreads) schedule(static) reduction(|:fail) if(n >= {pmin} && nthreads > 1)
  for (i = 0; i < n; ++i) {{
    const casadi_real* arg[TL_SZ_ARG + 1]; casadi_real* res[TL_SZ_RES + 1];
    casadi_int iw[TL_SZ_IW + 1]; casadi_real w[TL_SZ_W + 1];
    arg[0] = X + i * TL_NX; res[0] = Y + i * TL_NY;
    fail |= {name}(arg, res, iw, w, 0);
  }}
  return fail;
}}
/* the event crossing inside one sub-step (trackleg_gym.sim.roots.find_crossing, the same
   arithmetic and decisions): par = [h, j, fa, fb, g (a tenth of the tolerance), span, output
   index]; x holds the boundary state and is modified; y gets the output at the crossing;
   out = [tau, finite] */
static void tl_root1(double* x, const double* par, double* y, double* out, double* yc) {{
  const casadi_real* arg[TL_SZ_ARG + 1]; casadi_real* res[TL_SZ_RES + 1];
  casadi_int iw[TL_SZ_IW + 1]; casadi_real w[TL_SZ_W + 1];
  double h = par[0], fa = par[2], fb = par[3], g = par[4], span = par[5];
  long long j = (long long)par[1], iv = (long long)par[6], k, it;
  double a = (j > 1 ? (double)(j - 1) : 0.0) * h, b = (double)j * h, t0 = a, tol_t, c, fc, sum;
  int side = 0, have_b = 0, fin;
  arg[0] = x;
  if (j == 0 || fa <= 0) {{
    x[TL_NX - 1] = 0.0; res[0] = y; {name}(arg, res, iw, w, 0);
    fin = 1; for (k = 0; k < TL_NY; ++k) if (!isfinite(y[k])) fin = 0;
    out[0] = j == 0 ? 0.0 : a; out[1] = fin; return;
  }}
  tol_t = 1e-12 * (span > 1.0 ? span : 1.0);
  res[0] = yc;
  for (it = 0; it < 100; ++it) {{
    c = (a * fb - b * fa) / (fb - fa);
    if (!(a < c && c < b)) c = 0.5 * (a + b);
    x[TL_NX - 1] = c - t0;
    {name}(arg, res, iw, w, 0);
    fc = yc[iv];
    sum = 0.0; for (k = 0; k < TL_NY; ++k) sum += yc[k];
    if (!isfinite(sum)) {{ out[0] = c; out[1] = 0; return; }}
    if (fc < 0) {{
      b = c; fb = fc; for (k = 0; k < TL_NY; ++k) y[k] = yc[k]; have_b = 1;
      if (side == -1) fa *= 0.5;
      side = -1;
      if (-fc <= g) break;
    }} else if (fc <= g) {{
      b = c; fb = fc; for (k = 0; k < TL_NY; ++k) y[k] = yc[k]; have_b = 1;
      break;
    }} else {{
      a = c; fa = fc;
      if (side == 1) fb *= 0.5;
      side = 1;
    }}
    if (b - a <= tol_t) break;
  }}
  if (!have_b) {{
    x[TL_NX - 1] = b - t0; res[0] = y; {name}(arg, res, iw, w, 0);
    fin = 1; for (k = 0; k < TL_NY; ++k) if (!isfinite(y[k])) fin = 0;
    out[0] = b; out[1] = fin; return;
  }}
  out[0] = b; out[1] = 1;
}}
CASADI_SYMBOL_EXPORT int tl_root(double* x, const double* par, double* y, double* out) {{
  double yc[TL_NY + 1];
  tl_root1(x, par, y, out, yc);
  return 0;
}}
CASADI_SYMBOL_EXPORT int tl_root_batch(long long n, double* X, const double* P, double* Y, double* OUT,
                                       int nthreads) {{
  long long i;
#pragma omp parallel for num_threads(nthreads) schedule(dynamic, 4) if(n >= 64 && nthreads > 1)
  for (i = 0; i < n; ++i) {{
    double yc[TL_NY + 1];
    tl_root1(X + i * TL_NX, P + i * 7, Y + i * TL_NY, OUT + i * 2, yc);
  }}
  return 0;
}}
"""


def _hold_graph(f: CompiledFunction) -> None:
    """Mark ``f``'s graph most recently used; drop the least recently used
    graphs past :data:`PENDING_GRAPHS`."""
    k = id(f)
    ref = _GRAPHS.pop(k, None)
    _GRAPHS[k] = ref if ref is not None and ref() is f else weakref.ref(f)
    while len(_GRAPHS) > PENDING_GRAPHS:
        _, old = _GRAPHS.popitem(last=False)
        g = old()
        if g is not None:
            g._drop_graph()


def cache_dir() -> Path:
    """Directory of the compiled step libraries."""
    env = os.environ.get("TRACKLEG_CACHE_DIR")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "trackleg_gym" / "sim"


def _compiler() -> str | None:
    return os.environ.get("CC") or shutil.which("gcc") or shutil.which("cc")


def _default_threads() -> int:
    env = os.environ.get("TRACKLEG_THREADS")
    if env:
        try:
            return max(1, int(env))
        except ValueError:
            raise ValueError(f"TRACKLEG_THREADS = {env!r} is not accepted: need an integer >= 1") from None
    return max(1, min(os.cpu_count() or 1, 8))


def _function(lib: ctypes.CDLL, name: str, restype, *argtypes):
    """The function ``name`` of ``lib`` (None if it has none), holding ``lib``.

    Not ``lib.name``: a function pointer ctypes makes from a library refers to
    itself (and ``lib.name`` is also cached on ``lib``), a reference cycle that
    keeps the library loaded, and an evicted mode step with it, until the cyclic
    garbage collector runs; in a long run that is rarely. This one is freed, and
    frees the library, by reference counting."""
    try:
        address = _ctypes.dlsym(lib._handle, name)
    except OSError:
        return None
    f = ctypes.CFUNCTYPE(restype, *argtypes)(address)
    f.library = lib  # the library stays loaded while its function can be called
    return f


class CompiledFunction:
    """``y = f(x)`` on flat float64 vectors, single (:meth:`__call__`) or
    batched over rows (:meth:`batch`).

    Attributes:
        nx, ny: input and output lengths.
        backend: ``"c"`` or ``"casadi"``.
        x_buffer, y_buffer: the preallocated input and output vectors of
            :attr:`fast_eval` (owned by this object; write ``x_buffer`` in
            place, read ``y_buffer`` before the next call).
        fast_eval: ``fast_eval()`` evaluates ``x_buffer`` into ``y_buffer``
            without allocating (the generated C called directly on the "c"
            backend; a non-zero return value means the function reported a
            failure).
    """

    def __init__(self, nx: int, ny: int, backend: str, lib=None, fun: ca.Function | None = None,
                 path: Path | None = None, lane_builder: Callable[[], Callable | None] | None = None,
                 promote: Callable[[ca.Function], CompiledFunction | None] | None = None,
                 rebuild: Callable[[], ca.Function] | None = None):
        self.nx, self.ny, self.backend = nx, ny, backend
        self.path = path
        self._fun = fun
        self._lib = lib
        self._lane_builder = lane_builder
        self._lanes: Callable | None = None
        self._promote = promote  # compiles this function (a "casadi" one waiting for COMPILE_AFTER inputs)
        self._use_key = path.stem if path is not None else None  # (its inputs so far: _USES)
        self._rebuild = rebuild  # makes the graph again (PENDING_GRAPHS)
        if rebuild is not None:
            _hold_graph(self)
        self._x = np.zeros(nx)
        self._maps: dict[int, ca.Function] = {}
        self.threads = _default_threads()
        self._y = np.zeros(ny)
        self._root = None
        if lib is not None:
            self._attach(lib, path)
        else:
            self.fast_eval = self._eval_buffers
        self.x_buffer = self._x
        self.y_buffer = self._y

    def _attach(self, lib, path: Path | None) -> None:
        """Evaluate through the compiled library ``lib`` from now on (the
        buffers stay the same arrays)."""
        vp, ci = ctypes.c_void_p, ctypes.c_int
        ev = _function(lib, "tl_eval", ci, vp, vp)
        batch = _function(lib, "tl_batch", ci, ctypes.c_longlong, vp, vp, ci)
        if ev is None or batch is None:
            raise AttributeError(f"{path}: tl_eval or tl_batch missing from the library")
        self._eval, self._batch = ev, batch
        self._xp = self._x.ctypes.data
        self._yp = self._y.ctypes.data
        root = _function(lib, "tl_root", ci, vp, vp, vp, vp)  # (libraries built before it have none)
        if root is not None:
            self._root_batch = _function(lib, "tl_root_batch", ci, ctypes.c_longlong, vp, vp, vp, vp, ci)
            self._rx = np.zeros(self.nx)
            self._rpar = np.zeros(7)
            self._rout = np.zeros(2)
            self._rptr = (self._rx.ctypes.data, self._rpar.ctypes.data, self._rout.ctypes.data)
        self._root = root
        self.path = path
        self.fast_eval = functools.partial(ev, self._xp, self._yp)
        self._lib = lib
        self.backend = "c"

    def _count(self, n: int) -> bool:
        """Count ``n`` inputs of a function waiting to be compiled; at
        :data:`COMPILE_AFTER`, or if its graph was dropped twice
        (:data:`PENDING_GRAPHS`), compile it (in place). True if it now runs
        compiled."""
        key = self._use_key
        uses = _USES[key] = _USES.get(key, 0) + n
        if uses < COMPILE_AFTER and (self._fun is not None or _DROPS.get(key, 0) < 2):
            return False  # (back after its graph was dropped twice: compiled now)
        promote, self._promote = self._promote, None
        if promote is None:  # (another thread is compiling it)
            return self._lib is not None
        try:
            got = promote(self._fun if self._fun is not None else self._rebuild())  # (not held: compiled now)
        except BaseException:  # (an interrupt: compile at a later call)
            self._promote = promote
            raise
        if got is None:  # compiling failed (a DegradedWarning said why): the virtual machine for good,
            if self._fun is None:  # its graph kept
                self._fun = self._rebuild()
            self._rebuild = None
            _GRAPHS.pop(id(self), None)
            return False
        self._lane_builder = got._lane_builder
        self._attach(got._lib, got.path)
        _GRAPHS.pop(id(self), None)
        self._rebuild = None
        self._fun = None
        self._maps.clear()
        return True

    def _graph(self) -> ca.Function:
        """The CasADi function (made again if :data:`PENDING_GRAPHS` dropped it)."""
        if self._rebuild is not None:
            if self._fun is None:
                self._fun = self._rebuild()
            _hold_graph(self)
        return self._fun

    def _drop_graph(self) -> None:
        self._fun = None
        self._maps.clear()
        if self._use_key is not None:
            _DROPS[self._use_key] = _DROPS.get(self._use_key, 0) + 1

    @property
    def has_crossing(self) -> bool:
        """Whether :meth:`crossing` and :meth:`crossing_batch` run compiled (else they are None)."""
        return self._root is not None

    def crossing(self, x: np.ndarray, par) -> tuple[float, np.ndarray | None] | None:
        """The compiled event-crossing search of
        :func:`trackleg_gym.sim.roots.find_crossing` (the same arithmetic and
        decisions) on this one-sub-step function: ``x`` the input at the
        sub-step's start boundary, ``par = (h, j, fa, fb, g, span, index)``
        (``g`` a tenth of the event tolerance, ``index`` the event value's
        position in the output). Returns (tau, output at the crossing or
        None if not finite), or None without a compiled search."""
        if self._root is None:
            return None
        rx, rp, ro = self._rx, self._rpar, self._rout
        rx[:] = x
        rp[:] = par
        y = np.empty(self.ny)
        self._root(self._rptr[0], self._rptr[1], y.ctypes.data, self._rptr[2])
        return float(ro[0]), (y if ro[1] else None)

    def crossing_batch(self, X: np.ndarray, P: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """:meth:`crossing` of the rows of ``X`` (K, nx) with parameters
        ``P`` (K, 7): (tau (K,), outputs (K, ny), finite (K,) bool), or None
        without a compiled search."""
        if self._root is None:
            return None
        X = np.array(X, dtype=float, order="C")
        P = np.ascontiguousarray(P, dtype=float)
        K = X.shape[0]
        Y = np.empty((K, self.ny))
        out = np.empty((K, 2))
        if K:
            self._root_batch(K, X.ctypes.data, P.ctypes.data, Y.ctypes.data, out.ctypes.data, self.threads)
        return out[:, 0].copy(), Y, out[:, 1] != 0.0

    def _eval_buffers(self) -> int:
        # (the fast_eval of a function on the virtual machine; one who kept it keeps a working call
        # once the function is compiled)
        if self._lib is not None or (self._promote is not None and self._count(1)):
            return self._eval(self._xp, self._yp)
        self._y[:] = np.asarray(self._graph()(self._x)).ravel()
        return 0

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """Evaluate at one input vector (float64, length nx); returns a new array."""
        if self._lib is not None or (self._promote is not None and self._count(1)):
            self._x[:] = x
            self._eval(self._xp, self._yp)
            return self._y.copy()
        return np.asarray(self._graph()(x)).ravel()

    def lanes(self) -> Callable | None:
        """The lane kernel ``f(n, X, Y, threads)`` (built and loaded on the
        first call; None if disabled or unavailable)."""
        if self._lane_builder is not None:
            b, self._lane_builder = self._lane_builder, None
            self._lanes = b()
        return self._lanes

    def batch(self, X: np.ndarray) -> np.ndarray:
        """Evaluate at the rows of ``X`` (N, nx); returns (N, ny)."""
        X = np.ascontiguousarray(X, dtype=float)
        N = X.shape[0]
        # (a batch for the lane kernel compiles the function at once: module doc)
        if self._lib is not None or (self._promote is not None
                                     and self._count(N if N < LANE_MIN_ROWS else COMPILE_AFTER)):
            Y = np.empty((N, self.ny))
            if N >= LANE_MIN_ROWS and (self._lanes is not None or self._lane_builder is not None):
                f = self.lanes()
                if f is not None:
                    f(N, X.ctypes.data, Y.ctypes.data, self.threads)
                    return Y
            if N:
                self._batch(N, X.ctypes.data, Y.ctypes.data, self.threads)
            return Y
        if N == 0:
            return np.empty((0, self.ny))
        if N not in self._maps:
            fun = self._graph()
            self._maps[N] = fun.map(N, "thread", self.threads) if N > 1 else fun
        return np.asarray(self._maps[N](X.T)).reshape(self.ny, N).T.copy()


# ----------------------------------------------------------------------------- safe cache
# Every library in the cache has a manifest beside it (``<name>.so.json``: size
# and SHA-256 of the bytes the compiler wrote), both moved in with os.replace.
# A library is loaded only from bytes that match its manifest, read once into
# memory and handed to the dynamic loader through a private memory file (the
# bytes checked are the bytes loaded, and damage to the cache file later does
# not reach a running process). A library with no manifest (an older cache) is
# loaded first in a child process; a damaged one is deleted and rebuilt with
# one CacheWarning naming the file.
_MANIFEST_VERSION = 1


def _manifest_path(so: Path) -> Path:
    return so.with_name(so.name + ".json")


def _manifest_of(data: bytes) -> dict:
    return {"version": _MANIFEST_VERSION, "size": len(data), "sha256": hashlib.sha256(data).hexdigest()}


def _publish(out: Path, so: Path) -> None:
    """Move the freshly built ``out`` to ``so`` with its manifest (each atomically;
    the manifest last, so a reader never trusts a half-moved pair)."""
    man = _manifest_of(out.read_bytes())
    man["file"] = so.name
    tmp_man = out.with_name(out.name + ".json")
    tmp_man.write_text(json.dumps(man))
    os.replace(out, so)
    os.replace(tmp_man, _manifest_path(so))


def _probe_in_child(path: Path, symbol: str) -> str | None:
    """Load ``path`` and look up ``symbol`` in a child process: None if that
    worked, else the reason (a signal, an error)."""
    code = "import ctypes, sys; getattr(ctypes.CDLL(sys.argv[1]), sys.argv[2])"
    try:
        p = subprocess.run([sys.executable, "-c", code, str(path), symbol], capture_output=True,
                           text=True, timeout=120, check=False)
    except (OSError, subprocess.SubprocessError) as e:
        return f"the child process that loads it failed ({e})"
    if p.returncode == 0:
        return None
    if p.returncode < 0:
        try:
            sig = signal.Signals(-p.returncode).name
        except ValueError:
            sig = str(-p.returncode)
        return f"loading it kills a process ({sig})"
    last = (p.stderr.strip().splitlines() or ["?"])[-1]
    return f"it does not load ({last[-300:]})"


def _cached_bytes(so: Path, symbol: str) -> tuple[bytes | None, str | None]:
    """``(bytes, None)`` of a cached library that may be loaded, ``(None, None)``
    if there is none, ``(None, reason)`` if it is damaged."""
    try:
        data = so.read_bytes()
    except (FileNotFoundError, NotADirectoryError):
        return None, None
    except OSError as e:
        return None, f"unreadable ({e.strerror or e})"
    man_path = _manifest_path(so)
    try:
        man = json.loads(man_path.read_text())
    except FileNotFoundError:
        man = None
    except (OSError, ValueError) as e:
        return None, f"its manifest {man_path.name} is unreadable ({e})"
    if man is None:  # an older cache: try it where a crash cannot hurt, then adopt it
        why = _probe_in_child(so, symbol)
        if why is not None:
            return None, why
        try:
            tmp = man_path.with_name(f".{man_path.name}.{os.getpid()}")
            tmp.write_text(json.dumps({**_manifest_of(data), "file": so.name}))
            os.replace(tmp, man_path)
        except OSError:
            pass
        return data, None
    if not isinstance(man, dict) or man.get("version") != _MANIFEST_VERSION:
        return None, f"its manifest {man_path.name} is not a version-{_MANIFEST_VERSION} manifest"
    if man.get("size") != len(data):
        return None, f"size {len(data)} B differs from its manifest's {man.get('size')} B"
    if man.get("sha256") != hashlib.sha256(data).hexdigest():
        return None, "its SHA-256 differs from its manifest's"
    return data, None


_WARNED: set[str] = set()


def _warn_damaged(so: Path, reason: str) -> None:
    key = str(so)
    if key not in _WARNED:
        _WARNED.add(key)
        warnings.warn(f"compile cache: {so} is damaged ({reason}); deleting and rebuilding it",
                      CacheWarning, stacklevel=3)
    for f in (so, _manifest_path(so)):
        try:
            f.unlink()
        except OSError:
            pass


# Loaded libraries, one handle per distinct library and process while something
# (a CompiledFunction, a function pointer of it) holds it; the last reference
# gone, the library is unloaded (dlclose) and its memory file closed, so a long
# run that visits ever more contact modes, with their compiled steps in bounded
# caches, does not keep every library it ever loaded.
_OPENED: weakref.WeakValueDictionary[str, ctypes.CDLL] = weakref.WeakValueDictionary()
_MAX_MEMFDS = 256
_MEMFDS: set[int] = set()  # memory files of the loaded libraries
_KEPT: list = []  # the OpenMP runtime (pinned) and fds of libraries the loader did not unload
_UNLOAD: list[bool] = []  # [whether unloading is safe here], decided after the first load


def _unload_ready() -> bool:
    """Pin the OpenMP runtime the libraries link (one extra reference, never
    released: unloading it under its idle worker threads would crash) the first
    time a library is loaded; True if unloading libraries is then safe (Linux,
    with ``/proc/self/maps`` to find the runtime and ``_ctypes.dlclose``)."""
    if not _UNLOAD:
        ok = hasattr(_ctypes, "dlclose") and hasattr(os, "RTLD_NOLOAD")
        try:
            with open("/proc/self/maps") as fh:
                runtimes = {ln.split()[-1] for ln in fh if "libgomp" in ln and "/" in ln}
            _KEPT.extend(ctypes.CDLL(r) for r in sorted(runtimes))
        except OSError:
            runtimes = set()
        ok = ok and bool(runtimes)  # (no runtime found: cannot pin it, so never unload)
        _UNLOAD.append(ok)
    return _UNLOAD[0]


def _unload(handle: int, fd: int | None) -> None:
    """Unload a library nothing refers to any more (a weakref.finalize callback:
    takes no lock) and close its memory file. The loader knows a library by its
    path, so ``/proc/self/fd/N`` is released for reuse only if the library is
    really gone; if the loader kept it mapped, the fd stays open."""
    try:
        _ctypes.dlclose(handle)
    except OSError:
        return
    if fd is None:
        return
    try:
        still = _ctypes.dlopen(f"/proc/self/fd/{fd}", os.RTLD_NOLOAD)
    except OSError:
        still = 0
    if still:
        _ctypes.dlclose(still)
        _KEPT.append(fd)
    else:
        _MEMFDS.discard(fd)
        os.close(fd)


def _dlopen(data: bytes, path: Path):
    """``ctypes.CDLL`` of the verified bytes ``data``: through a private memory
    file where the platform has one (kept open while the library is loaded: the
    loader knows a library by its path, so ``/proc/self/fd/N`` must stay
    unique), else of ``path``. One handle per distinct library and process;
    unloaded when the last reference to it goes (see :data:`_OPENED`)."""
    sha = hashlib.sha256(data).hexdigest()
    lib = _OPENED.get(sha)
    if lib is not None:
        return lib
    fd = None
    if hasattr(os, "memfd_create") and os.path.isdir("/proc/self/fd") and len(_MEMFDS) < _MAX_MEMFDS:
        try:
            fd = os.memfd_create(path.name, getattr(os, "MFD_CLOEXEC", 0))
            view = memoryview(data)
            while view:
                view = view[os.write(fd, view):]
            lib = ctypes.CDLL(f"/proc/self/fd/{fd}")
            _MEMFDS.add(fd)
        except OSError:
            if fd is not None:
                os.close(fd)
            fd, lib = None, None
    if lib is None:
        lib = ctypes.CDLL(str(path))
    if _unload_ready():
        weakref.finalize(lib, _unload, lib._handle, fd).atexit = False
    _OPENED[sha] = lib
    return lib


@contextlib.contextmanager
def _file_lock(d: Path, name: str):
    """An exclusive lock (``fcntl.flock``) on ``d/name.lock`` across processes;
    nothing where locks are unavailable (no fcntl, read-only directory)."""
    fh = None
    try:
        import fcntl

        d.mkdir(parents=True, exist_ok=True)
        fh = open(d / f"{name}.lock", "a")  # noqa: SIM115
        fcntl.flock(fh, fcntl.LOCK_EX)
    except (ImportError, OSError):
        if fh is not None:
            fh.close()
        fh = None
    try:
        yield
    finally:
        if fh is not None:
            fh.close()  # releases the lock


def _load_cached(so: Path, symbol: str, loader: Callable):
    """``loader(lib)`` of the cached library ``so`` if it is there and whole;
    None if it is missing or damaged (a damaged one is deleted, with a warning)."""
    data, why = _cached_bytes(so, symbol)
    if data is None:
        if why is not None:
            _warn_damaged(so, why)
        return None
    try:
        return loader(_dlopen(data, so))
    except (OSError, AttributeError, RuntimeError) as e:
        _warn_damaged(so, str(e))
        return None


def _load(path: Path, nx: int, ny: int, lane_builder=None, lib=None) -> CompiledFunction:
    if lib is None:
        lib = _dlopen(path.read_bytes(), path)
    dims = (ctypes.c_longlong * 2)()
    tl_dims = _function(lib, "tl_dims", ctypes.c_int, ctypes.c_void_p)
    if tl_dims is None:
        raise RuntimeError(f"{path}: no tl_dims in the library")
    tl_dims(dims)
    # (the step functions have dense outputs; a sparse one would be written compressed)
    if (dims[0], dims[1]) != (nx, ny):
        raise RuntimeError(f"{path}: dimensions {tuple(dims)} != expected {(nx, ny)}")
    return CompiledFunction(nx, ny, "c", lib=lib, path=path, lane_builder=lane_builder)


_AVX512: bool | None = None


def _has_avx512() -> bool:
    """Whether the CPU reports AVX-512F (Linux ``/proc/cpuinfo``; False elsewhere)."""
    global _AVX512
    if _AVX512 is None:
        _AVX512 = False
        try:
            with open("/proc/cpuinfo") as fh:
                for line in fh:
                    if line.startswith("flags"):
                        _AVX512 = "avx512f" in line.split()
                        break
        except OSError:
            pass
    return _AVX512


def _lane_width() -> int:
    """``$TRACKLEG_LANES``, default 8 on AVX-512 machines (glibc's 8-lane vector
    sin/cos; about 20-35 % faster than 4 lanes for the catalog robots, measured
    on a 2-core Xeon), else 4."""
    env = os.environ.get("TRACKLEG_LANES")
    if env is None or env == "":
        return 8 if _has_avx512() else 4
    try:
        w = int(env)
    except ValueError:
        w = -1
    if w < 0 or w & (w - 1):
        raise ValueError(f"TRACKLEG_LANES = {env!r} is not accepted: need 0 (off) or a power of two (lanes)")
    return w


_CPU_KEY: str | None = None


def _cpu_key() -> str:
    """What ``-march=native`` depends on (the lane library is machine specific)."""
    global _CPU_KEY
    if _CPU_KEY is None:
        txt = platform.machine() + platform.processor()
        try:
            with open("/proc/cpuinfo") as fh:
                for line in fh:
                    if line.startswith(("flags", "model name", "Features", "CPU part")):
                        txt += line
                    if line.strip() == "":
                        break
        except OSError:
            pass
        _CPU_KEY = hashlib.sha256(txt.encode()).hexdigest()[:16]
    return _CPU_KEY


def _build_lanes(h: str, cc: str, build: Callable[[], ca.Function], nx: int, ny: int, width: int):
    """Build (or load from the cache) the lane kernel of ``build()``; None on failure."""
    from . import lanes as _lanes

    d = cache_dir()
    lkey = hashlib.sha256((h + "|" + " ".join(_lanes.LANE_FLAGS + _lanes.FAST_FLAGS) + f"|{width}|"
                           + _cpu_key() + "|" + Path(_lanes.__file__).read_text()).encode()).hexdigest()[:24]
    so = d / f"tl_{lkey}_lanes.so"

    def load(lib):
        f = _function(lib, "tl_lanes", ctypes.c_int, ctypes.c_longlong, ctypes.c_void_p, ctypes.c_void_p,
                      ctypes.c_int)
        if f is None:
            raise AttributeError(f"{so}: no tl_lanes in the library")
        return f

    with _LOCK, _file_lock(d, so.stem):
        f = _load_cached(so, "tl_lanes", load)
        if f is not None:
            return f
        try:
            fun = build()
            if fun.nnz_in(0) != nx or fun.numel_out(0) != ny:
                return None
            src_text = _lanes.lane_source(fun, width, parallel_min_rows=PARALLEL_MIN_ROWS)
            d.mkdir(parents=True, exist_ok=True)
            with tempfile.TemporaryDirectory(dir=d) as tmp:
                src = Path(tmp) / "tl_lanes.c"
                src.write_text(src_text)
                out = Path(tmp) / "tl_lanes.so"
                _lanes.compile_lanes(cc, src, out)
                _publish(out, so)
            f = _load_cached(so, "tl_lanes", load)
            if f is None:
                raise RuntimeError(f"the lane library {so} just built does not load")
            return f
        except (OSError, ValueError, RuntimeError, AttributeError) as e:
            _degraded(f"the SIMD lane kernel is unavailable ({_one_line(e)}); batches use the scalar library")
            return None


def compile_function(key: str, build: Callable[[], ca.Function], nx: int, ny: int,
                     backend: str = "auto") -> CompiledFunction:
    """A compiled ``y = f(x)``.

    With ``backend="auto"`` and :data:`COMPILE_AFTER` > 0 a function whose
    library is not in the cache starts on the CasADi virtual machine and is
    compiled in place after that many inputs (module doc); ``"c"`` compiles
    at once.

    Args:
        key: a string that determines the function completely (hashed into
            the cache file name; the C source is generated only on a miss).
        build: returns the :class:`casadi.Function` (one input, one output).
        nx, ny: input and output lengths.
        backend: ``"auto"``, ``"c"`` or ``"casadi"``.

    Raises:
        ValueError: unknown backend.
        RuntimeError: ``backend="c"`` and compiling failed.
    """
    if backend not in BACKENDS:
        raise ValueError(f"backend {backend!r} is not accepted; use one of {BACKENDS}")
    if backend == "casadi":
        return CompiledFunction(nx, ny, "casadi", fun=build())
    cc = _compiler()
    if cc is None:
        if backend == "c":
            raise RuntimeError("backend 'c' needs a C compiler (gcc or $CC); none found")
        _degraded("no C compiler found (gcc, cc or $CC)")
        return CompiledFunction(nx, ny, "casadi", fun=build())
    flags_key = os.environ.get("TRACKLEG_CFLAGS", "-O1")
    h = hashlib.sha256((key + "|" + ca.__version__ + "|" + cc + "|" + flags_key).encode()).hexdigest()[:24]
    d = cache_dir()
    so = d / f"tl_{h}.so"
    width = _lane_width()
    lane_builder = (lambda: _build_lanes(h, cc, build, nx, ny, width)) if width > 1 else None
    def loader(lib):
        return _load(so, nx, ny, lane_builder, lib=lib)

    # a Ctrl-C inside CasADi's code generation would surface as a RuntimeError
    # and be taken for a compiler failure (a slow fallback, the run going on)
    with _LOCK, _file_lock(d, so.stem), interruptible():
        cf = _load_cached(so, "tl_batch", loader)
        if cf is not None:
            return cf
        fun = _dense(build())
        # (made again in this process, as a mode step evicted from its bounded cache: it came back,
        # compiled now, so that its graph is not made at each return)
        if backend == "c" or COMPILE_AFTER == 0 or so.stem in _USES:
            return _compile_or_degrade(fun, cc, so, nx, ny, loader, backend)
        _USES[so.stem] = 0

    def promote(fun: ca.Function) -> CompiledFunction | None:
        with _LOCK, _file_lock(d, so.stem), interruptible():
            got = _load_cached(so, "tl_batch", loader)  # (another process may have built it meanwhile)
            if got is not None:
                return got
            got = _compile_or_degrade(fun, cc, so, nx, ny, loader, "auto")
            return got if got.backend == "c" else None

    # (the closures hold build, not the graph: PENDING_GRAPHS bounds the graphs kept)
    return CompiledFunction(nx, ny, "casadi", fun=fun, path=so, promote=promote, rebuild=lambda: _dense(build()))


def _dense(fun: ca.Function) -> ca.Function:
    """``fun`` with a dense output (generated C would write a compressed vector)."""
    if fun.sparsity_out(0).is_dense():
        return fun
    xs = ca.MX.sym("x", fun.size1_in(0))
    return ca.Function(fun.name(), [xs], [ca.densify(fun(xs))])


def _compile_or_degrade(fun: ca.Function, cc: str, so: Path, nx: int, ny: int, loader: Callable,
                        backend: str) -> CompiledFunction:
    """Generate C for ``fun``, compile it into the cache as ``so`` and load it
    (``loader``); if that fails: raise for ``backend="c"``, else the
    ``"casadi"`` function with a DegradedWarning. The caller holds the locks."""
    d = so.parent
    try:
        d.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(dir=d) as tmp:
            src = Path(tmp) / "tl_step.c"
            cwd = os.getcwd()
            os.chdir(tmp)
            try:
                fun.generate("tl_step.c", {"with_header": False})
            finally:
                os.chdir(cwd)
            with open(src, "a") as fh:
                fh.write(_DRIVER.format(nx=nx, ny=ny, sz_arg=fun.sz_arg(), sz_res=fun.sz_res(),
                                        sz_iw=fun.sz_iw(), sz_w=fun.sz_w(), name=fun.name(),
                                        pmin=PARALLEL_MIN_ROWS))
            out = Path(tmp) / "tl_step.so"
            flags = os.environ.get("TRACKLEG_CFLAGS", "-O1").split()
            cmd = [cc, *flags, "-fPIC", "-shared", "-fopenmp", str(src), "-o", str(out), "-lm"]
            p = subprocess.run(cmd, capture_output=True, text=True, check=False)
            if p.returncode != 0:
                raise RuntimeError(f"compiling the step failed: {' '.join(cmd)}\n{p.stderr[-2000:]}")
            _publish(out, so)  # atomic: concurrent processes see a whole file
        cf = _load_cached(so, "tl_batch", loader)
        if cf is None:
            raise RuntimeError(f"the library {so} just built does not load")
        return cf
    except (OSError, RuntimeError) as e:
        if backend == "c":
            raise
        _degraded(f"compiling into the cache {d} failed ({_one_line(e)})")
        return CompiledFunction(nx, ny, "casadi", fun=fun)


def _one_line(e: BaseException) -> str:
    text = " ".join(str(e).split())
    return text if len(text) <= 300 else text[:297] + "..."


_DEGRADED: set[str] = set()


def _degraded(reason: str) -> None:
    """One :class:`DegradedWarning` per process and kind of reason."""
    kind = reason.split("(")[0]
    if kind not in _DEGRADED:
        _DEGRADED.add(kind)
        if "lane kernel" in kind:
            msg = f"trackleg_gym: {reason}"
        else:
            msg = (f"trackleg_gym: the compiled C path is unavailable: {reason}; the step runs on "
                   f"casadi.Function (several times slower per call)")
        warnings.warn(msg, DegradedWarning, stacklevel=3)
