"""A library of solved plans: nearest-neighbour warm starts for cold plans.

A cold plan of a hard task (the ArticulatedUGV's step climb: four contact
phases, a leg swung over the step) from the default key-frame guess takes
many times the IPOPT iterations of one warm-started from a solved plan
nearby. A solved plan from a nearby start to a nearby goal, interpolated
onto the new task's nodes, starts IPOPT close to the new solution. :class:`PlanLibrary` keeps such plans per env:

* shipped: ``training/data/plans/<Name>-v0.npz``, made by
  ``scripts/build_plan_library.py`` from training seeds (never the
  evaluation seeds);
* learned (opt-in): with ``TRACKLEG_PLAN_CACHE=DIR`` (or ``=default`` for
  ``$XDG_CACHE_HOME/trackleg_gym/plans``, ``~/.cache/...``), the plans the
  expert solves the hard way (more than ``LEARN_ITERATIONS`` IPOPT
  iterations) are added there, one ``.npz`` per plan, written atomically,
  and read back by later processes. Off by default, so that a run's cold
  plans do not depend on what earlier runs solved.

Nearness: the squared distance of the goal vectors plus that of the start's
body coordinates (the wheel contact coordinates left out), among plans of
the same mode sequence.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

import numpy as np

__all__ = ["PlanLibrary", "shipped_path", "cache_dir", "fingerprint", "LEARN_ITERATIONS", "MAX_LEARNED"]

_DATA = Path(__file__).resolve().parent / "data" / "plans"


def shipped_path(env_id: str) -> Path:
    """The shipped library file of ``env_id`` (it may not exist)."""
    return _DATA / (env_id.split("/")[-1] + ".npz")


#: a plan that took more IPOPT iterations than this is added to the learned cache
LEARN_ITERATIONS = 50
#: at most this many learned plans per env
MAX_LEARNED = 200


def cache_dir() -> Path | None:
    """The learned plans' directory (``TRACKLEG_PLAN_CACHE``), or None (off, the default)."""
    env = (os.environ.get("TRACKLEG_PLAN_CACHE") or "").strip()
    if env.lower() in ("", "off", "0", "none"):
        return None
    if env.lower() == "default":
        base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
        return Path(base) / "trackleg_gym" / "plans"
    return Path(env)


def _to_arrays(goal, q0, res) -> dict[str, np.ndarray]:
    d = {"goal": np.asarray(goal, float), "q0": np.asarray(q0, float), "t": np.asarray(res.t, float),
         "q": np.asarray(res.q, float), "v": np.asarray(res.v, float), "a": np.asarray(res.a, float),
         "u": np.asarray(res.u, float), "phase": np.asarray(res.phase, int),
         "phase_times": np.asarray(res.phase_times, float), "modes": np.array([str(m) for m in res.modes]),
         "objective": np.float64(res.objective)}
    for k, lam in enumerate(res.lam_phases):
        d[f"lam{k}"] = np.asarray(lam, float)
    raw = getattr(res, "_raw", None) or {}
    if raw.get("key") is not None and "x" in raw:
        # the NLP point and its multipliers, for a task of the same structure
        d.update(x=np.asarray(raw["x"], float), lam_x=np.asarray(raw["lam_x"], float),
                 lam_g=np.asarray(raw["lam_g"], float), fingerprint=np.array(fingerprint(raw["key"][0])),
                 nlp=np.array([str(raw["key"][1]), str(raw["key"][2]), str(raw["key"][3])]))
    return d


def fingerprint(structure_key) -> str:
    """A stable digest of a task's :meth:`~planners.Task.structure_key` (its
    repr: robot, terrain, phases, constraint kinds; the same in every process)."""
    return hashlib.sha1(repr(structure_key).encode()).hexdigest()


def _from_arrays(d, robot, task=None):
    from planners.result import Result

    modes = tuple(str(m) for m in d["modes"])
    lam_phases = tuple(np.asarray(d[f"lam{k}"], float) for k in range(len(modes)))
    ncmax = max((l.shape[1] for l in lam_phases), default=0)
    lam = np.vstack([np.hstack([l, np.full((l.shape[0], ncmax - l.shape[1]), np.nan)]) for l in lam_phases])
    return Result(task="library", success=True, status="library", objective=float(d["objective"]),
                  iterations=0, solve_time=0.0, setup_time=0.0, cache_hit=False, transcription="trapezoid",
                  constraint_level="all", t=np.asarray(d["t"]), q=np.asarray(d["q"]), v=np.asarray(d["v"]),
                  a=np.asarray(d["a"]), u=np.asarray(d["u"]), lam=lam, lam_phases=lam_phases,
                  phase=np.asarray(d["phase"]), modes=modes,
                  phase_times=tuple((float(a), float(b)) for a, b in np.asarray(d["phase_times"])),
                  coordinates=tuple(robot.coordinates), actuators=tuple(robot.actuators), violations=(),
                  max_violation=0.0, robot=robot, _raw=_raw_for(d, task))


def _raw_for(d, task) -> dict:
    """The stored NLP point as a primal-dual warm start for ``task`` where
    its structure is the stored plan's (else empty: primal interpolation)."""
    if task is None or "fingerprint" not in d:
        return {}
    key = task.structure_key()
    if str(d["fingerprint"]) != fingerprint(key):
        return {}
    method, level, elim = (str(x) for x in d["nlp"])
    return {"x": np.asarray(d["x"], float), "lam_x": np.asarray(d["lam_x"], float),
            "lam_g": np.asarray(d["lam_g"], float), "key": (key, method, level, elim)}


class PlanLibrary:
    """Solved plans of one env (see the module doc).

    Args:
        env_id: the env id.
        robot: its robot (the plans' coordinates).
        shipped: the shipped file (default :func:`shipped_path`); None = none.
        cache: the learned plans' directory (default :func:`cache_dir`); None = none.
    """

    def __init__(self, env_id: str, robot, shipped: Path | str | None | bool = True,
                 cache: Path | str | None | bool = True):
        self.env_id = env_id
        self.robot = robot
        self.shipped = shipped_path(env_id) if shipped is True else (Path(shipped) if shipped else None)
        c = cache_dir() if cache is True else (Path(cache) if cache else None)
        self.cache = (c / env_id.split("/")[-1]) if c is not None else None
        self._body = [i for i, c in enumerate(robot.coordinates)
                      if not (c.startswith("phi_") or c.startswith("arc_"))]
        self.entries: list[tuple[np.ndarray, np.ndarray, tuple, dict]] = []
        self._load()

    def __len__(self) -> int:
        return len(self.entries)

    def _add_entry(self, d) -> None:
        d = {k: np.asarray(d[k]) for k in d}
        if d["q0"].shape != (self.robot.nq,) or d["q"].shape[1] != self.robot.nq:
            return  # a plan of another robot version: ignored
        self.entries.append((d["goal"].astype(float), d["q0"][self._body].astype(float),
                             tuple(str(m) for m in d["modes"]), d))

    def _load(self) -> None:
        if self.shipped is not None and self.shipped.is_file():
            with np.load(self.shipped) as z:
                n = int(z["count"])
                for i in range(n):
                    pre = f"p{i}_"
                    self._add_entry({k[len(pre):]: z[k] for k in z.files if k.startswith(pre)})
        if self.cache is not None and self.cache.is_dir():
            for f in sorted(self.cache.glob("*.npz")):
                try:
                    with np.load(f) as z:
                        self._add_entry({k: z[k] for k in z.files})
                except (OSError, ValueError, KeyError):
                    continue  # a damaged cache file: skipped

    def nearest(self, goal, q0, modes, task=None) -> object | None:
        """The stored plan nearest (goal, start) with the mode sequence
        ``modes``, as a planners Result, or None. With ``task`` of the
        stored plan's NLP structure the Result carries its NLP point and
        multipliers (a primal-dual warm start); else its trajectories are
        interpolated (primal)."""
        goal = np.asarray(goal, float)
        qb = np.asarray(q0, float)[self._body]
        modes = tuple(str(m) for m in modes)
        best, bd = None, np.inf
        for g, q, m, d in self.entries:
            if m != modes or g.shape != goal.shape:
                continue
            dist = float(np.sum((g - goal) ** 2) + np.sum((q - qb) ** 2))
            if dist < bd:
                best, bd = d, dist
        return _from_arrays(best, self.robot, task) if best is not None else None

    def add(self, goal, q0, result) -> Path | None:
        """Keep a solved plan (in memory, and in the cache directory if any).
        Returns the file written, or None."""
        if not getattr(result, "success", False):
            raise ValueError("PlanLibrary.add: only solved plans are kept")
        d = _to_arrays(goal, q0, result)
        self._add_entry(d)
        if self.cache is None or (self.cache.is_dir() and
                                  sum(1 for _ in self.cache.glob("*.npz")) >= MAX_LEARNED):
            return None
        key = hashlib.sha1(np.concatenate([d["goal"], d["q0"]]).tobytes()).hexdigest()[:16]
        try:
            self.cache.mkdir(parents=True, exist_ok=True)
            path = self.cache / f"{key}.npz"
            tmp = self.cache / f".{key}.{os.getpid()}.tmp.npz"
            np.savez_compressed(tmp, **d)
            tmp.replace(path)
            return path
        except OSError:
            return None  # a read-only cache: the plan stays in memory

    def save_shipped(self, path: Path | str) -> Path:
        """Write every entry into one library file (``scripts/build_plan_library.py``)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        out = {"count": np.int64(len(self.entries))}
        for i, (_, _, _, d) in enumerate(self.entries):
            for k, v in d.items():
                out[f"p{i}_{k}"] = v
        tmp = path.with_name(path.name + ".tmp.npz")
        np.savez_compressed(tmp, **out)
        tmp.replace(path)
        return path
