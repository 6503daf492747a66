"""The demonstration dataset format (``trackleg-demos``, version 1).

A dataset is a directory::

    DIR/
      dataset.json            # what every episode shares (see DatasetMeta)
      ep-00000000.npz         # one file per episode, named by its seed
      ep-00000001.npz
      ...

Each episode file is written atomically (to ``ep-<seed>.npz.tmp``, then
renamed), so a file that exists is complete; an interrupted run leaves at most
stale ``*.tmp`` files, which the loader ignores and the generator removes. A
seed names exactly one file, so re-running a generation resumes it: seeds that
already have a file are skipped, and nothing can be duplicated.

Episode arrays (``T`` env steps, control period ``dt`` of the env; ``nq``,
``nu`` of the robot; ``K`` planner nodes), all loadable with
``np.load(..., allow_pickle=False)``:

=================  ===============  ================================================
key                shape / dtype    meaning
=================  ===============  ================================================
seed               () int64         the reset seed that drew goal and start
status             () str           planner status ("Solve_Succeeded", ...)
success            () bool          the plan converged and is feasible
attempts           () str           JSON list of {warm_start, status, iterations,
                                    solve_time} for every solve tried
objective          () float64       planner objective (NaN when failed)
goal               (G,) float64     the env's goal vector for this episode
start_q, start_v   (nq,) float64    the start state the env drew
plan_t             (K,) float64     planner node times, s
plan_q, plan_v     (K, nq) float64  planned states at the nodes
plan_u             (K, nu) float64  planned controls at the nodes, N or N m
plan_mode          (K,) str         contact mode at each node
t                  (T+1,) float64   env times k dt, s
observations       (T+1, O) float32 what the tracking env observes along the plan
actions            (T, nu) float32  normalized actions in [-1, 1] (mean planned
                                    control over each control period / limits)
ref_q, ref_v       (T+1, nq)        the plan sampled at the env times
ref_u              (T, nu)          the physical controls behind ``actions``
=================  ===============  ================================================

A failed plan is stored too (``success`` False, the trajectory arrays with
length 0), so failures are counted and never silently dropped; the loader
skips them unless asked.
"""

from __future__ import annotations

import dataclasses
import json
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator, Mapping

import numpy as np

__all__ = [
    "FORMAT", "FORMAT_VERSION", "DatasetMeta", "Episode", "Dataset",
    "episode_path", "write_episode", "write_meta", "read_meta", "load_demos", "existing_seeds",
    "clean_stale",
]

FORMAT = "trackleg-demos"
FORMAT_VERSION = 1
_EP_RE = re.compile(r"^ep-(\d{8,})\.npz$")
_TRAJ_KEYS = ("t", "observations", "actions", "ref_q", "ref_v", "ref_u")
_PLAN_KEYS = ("plan_t", "plan_q", "plan_v", "plan_u", "plan_mode")


@dataclass(frozen=True)
class DatasetMeta:
    """What every episode of a dataset shares (``dataset.json``).

    Attributes:
        env_id: Gymnasium id of the (tracking) environment.
        env_kwargs: the other ``gym.make`` keyword arguments used.
        dt: env control period, s.
        obs_dim, act_dim: observation and action sizes.
        coordinates, actuators: names of q and u (robot order).
        effort_limits: (nu,) the scale of a normalized action, N or N m.
        planner: planner settings (nodes, transcription, horizon, ...).
        format, version: ``"trackleg-demos"``, 1.
        extra: free-form (DART noise, generator version, ...).
    """

    env_id: str
    dt: float
    obs_dim: int
    act_dim: int
    coordinates: tuple[str, ...]
    actuators: tuple[str, ...]
    effort_limits: tuple[float, ...]
    env_kwargs: Mapping[str, Any] = field(default_factory=dict)
    planner: Mapping[str, Any] = field(default_factory=dict)
    format: str = FORMAT
    version: int = FORMAT_VERSION
    extra: Mapping[str, Any] = field(default_factory=dict)

    def to_json(self) -> str:
        d = dataclasses.asdict(self)
        return json.dumps(d, indent=2, sort_keys=True, default=_json_default)

    @classmethod
    def from_json(cls, text: str) -> "DatasetMeta":
        d = json.loads(text)
        if d.get("format") != FORMAT:
            raise ValueError(f"not a {FORMAT} dataset (format={d.get('format')!r})")
        if int(d.get("version", 0)) > FORMAT_VERSION:
            raise ValueError(f"dataset version {d['version']} is newer than {FORMAT_VERSION}")
        for k in ("coordinates", "actuators", "effort_limits"):
            d[k] = tuple(d[k])
        known = {f.name for f in dataclasses.fields(cls)}
        return cls(**{k: v for k, v in d.items() if k in known})

    def compatible(self, other: "DatasetMeta") -> bool:
        """Same env, kwargs, dt and shapes (a resumed run must match)."""
        a, b = json.loads(self.to_json()), json.loads(other.to_json())
        keys = ("env_id", "env_kwargs", "dt", "obs_dim", "act_dim", "coordinates", "actuators")
        return all(a[k] == b[k] for k in keys)


def _json_default(x):
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, (set, tuple)):
        return list(x)
    return str(x)


@dataclass(frozen=True)
class Episode:
    """One demonstration (the arrays of an episode file; see the module doc)."""

    seed: int
    status: str
    success: bool
    objective: float
    attempts: tuple[dict, ...]
    goal: np.ndarray
    start_q: np.ndarray
    start_v: np.ndarray
    plan_t: np.ndarray
    plan_q: np.ndarray
    plan_v: np.ndarray
    plan_u: np.ndarray
    plan_mode: np.ndarray
    t: np.ndarray
    observations: np.ndarray
    actions: np.ndarray
    ref_q: np.ndarray
    ref_v: np.ndarray
    ref_u: np.ndarray

    @property
    def steps(self) -> int:
        return int(self.actions.shape[0])

    def reference(self) -> dict[str, np.ndarray]:
        """The planned trajectory as (times, states, controls) at the planner nodes."""
        return {"t": self.plan_t, "q": self.plan_q, "v": self.plan_v, "u": self.plan_u,
                "mode": self.plan_mode}


def episode_path(root: str | Path, seed: int) -> Path:
    if int(seed) < 0:
        raise ValueError(f"seed {seed} must be >= 0")
    return Path(root) / f"ep-{int(seed):08d}.npz"


def _atomic_write(path: Path, writer) -> None:
    tmp = path.with_name(path.name + f".{os.getpid()}.tmp")
    try:
        with open(tmp, "wb") as f:
            writer(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)  # atomic on POSIX
    finally:
        if tmp.exists():
            tmp.unlink()


def write_episode(root: str | Path, data: Mapping[str, Any]) -> Path:
    """Write one episode atomically as ``ep-<seed>.npz``; returns its path.

    ``data`` holds the keys of the module table; missing trajectory keys (a
    failed plan) are written with length 0.

    Raises:
        ValueError: a missing required key, or inconsistent shapes.
    """
    for k in ("seed", "status", "success"):
        if k not in data:
            raise ValueError(f"episode data lacks {k!r}")
    arrays: dict[str, np.ndarray] = {}
    arrays["seed"] = np.int64(data["seed"])
    arrays["status"] = np.str_(str(data["status"]))
    arrays["success"] = np.bool_(bool(data["success"]))
    arrays["objective"] = np.float64(data.get("objective", np.nan))
    arrays["attempts"] = np.str_(json.dumps(list(data.get("attempts", [])), default=_json_default))
    for k in ("goal", "start_q", "start_v"):
        arrays[k] = np.asarray(data.get(k, np.zeros(0)), dtype=np.float64).reshape(-1)
    for k in _PLAN_KEYS + _TRAJ_KEYS:
        v = data.get(k)
        if v is None:
            v = np.zeros((0,), dtype=np.str_ if k == "plan_mode" else np.float64)
        if k == "plan_mode":
            arrays[k] = np.asarray(v, dtype=np.str_)
        elif k in ("observations", "actions"):
            arrays[k] = np.asarray(v, dtype=np.float32)
        else:
            arrays[k] = np.asarray(v, dtype=np.float64)
    if arrays["success"]:
        T = arrays["actions"].shape[0]
        checks = {"t": T + 1, "observations": T + 1, "ref_q": T + 1, "ref_v": T + 1, "ref_u": T}
        for k, n in checks.items():
            if arrays[k].shape[0] != n:
                raise ValueError(f"episode {data['seed']}: {k} has {arrays[k].shape[0]} rows, expected {n}")
        for k in ("observations", "actions"):
            if not np.all(np.isfinite(arrays[k])):
                raise ValueError(f"episode {data['seed']}: {k} is not finite")
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    path = episode_path(root, int(data["seed"]))
    _atomic_write(path, lambda f: np.savez(f, **arrays))
    return path


def write_meta(root: str | Path, meta: DatasetMeta) -> Path:
    """Write ``dataset.json`` atomically. If one exists it must be compatible.

    Raises:
        ValueError: the directory holds a dataset of another env or shape.
    """
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    path = root / "dataset.json"
    if path.exists():
        old = DatasetMeta.from_json(path.read_text())
        if not old.compatible(meta):
            raise ValueError(
                f"{root} already holds a dataset of {old.env_id} (dt {old.dt}, obs {old.obs_dim}, "
                f"kwargs {dict(old.env_kwargs)}); it does not match {meta.env_id} (dt {meta.dt}, obs "
                f"{meta.obs_dim}, kwargs {dict(meta.env_kwargs)}): use another --out"
            )
    _atomic_write(path, lambda f: f.write(meta.to_json().encode()))
    return path


def read_meta(root: str | Path) -> DatasetMeta:
    path = Path(root) / "dataset.json"
    if not path.is_file():
        raise ValueError(f"{root} is not a demos dataset: no dataset.json")
    return DatasetMeta.from_json(path.read_text())


def existing_seeds(root: str | Path) -> list[int]:
    """Seeds that already have a complete episode file."""
    root = Path(root)
    if not root.is_dir():
        return []
    out = []
    for p in root.iterdir():
        m = _EP_RE.match(p.name)
        if m:
            out.append(int(m.group(1)))
    return sorted(out)


def clean_stale(root: str | Path) -> int:
    """Remove ``*.tmp`` files an interrupted run left; returns how many."""
    root = Path(root)
    n = 0
    if root.is_dir():
        for p in root.glob("*.tmp"):
            p.unlink(missing_ok=True)
            n += 1
    return n


def _read_episode(path: Path) -> Episode:
    with np.load(path, allow_pickle=False) as z:
        d = {k: z[k] for k in z.files}
    return Episode(
        seed=int(d["seed"]),
        status=str(d["status"]),
        success=bool(d["success"]),
        objective=float(d["objective"]),
        attempts=tuple(json.loads(str(d["attempts"]))),
        goal=d["goal"], start_q=d["start_q"], start_v=d["start_v"],
        plan_t=d["plan_t"], plan_q=d["plan_q"], plan_v=d["plan_v"], plan_u=d["plan_u"],
        plan_mode=d["plan_mode"],
        t=d["t"], observations=d["observations"], actions=d["actions"],
        ref_q=d["ref_q"], ref_v=d["ref_v"], ref_u=d["ref_u"],
    )


class Dataset:
    """A demos directory opened for reading (see :func:`load_demos`).

    Attributes:
        root: the directory.
        meta: its :class:`DatasetMeta`.
        seeds: seeds of all stored episodes (successful or not), sorted.
    """

    def __init__(self, root: str | Path):
        self.root = Path(root)
        self.meta = read_meta(self.root)
        self.seeds = existing_seeds(self.root)

    def __len__(self) -> int:
        return len(self.seeds)

    def episode(self, seed: int) -> Episode:
        p = episode_path(self.root, seed)
        if not p.is_file():
            raise ValueError(f"{self.root} has no episode for seed {seed}")
        return _read_episode(p)

    def episodes(self, successful_only: bool = True) -> Iterator[Episode]:
        """Yield episodes in seed order (only converged plans by default)."""
        for s in self.seeds:
            ep = self.episode(s)
            if ep.success or not successful_only:
                yield ep

    def failures(self) -> list[tuple[int, str]]:
        """(seed, status) of every failed plan."""
        return [(e.seed, e.status) for e in self.episodes(successful_only=False) if not e.success]

    def arrays(self, seeds=None) -> tuple[np.ndarray, np.ndarray]:
        """All (observations[:-1], actions) of successful episodes, stacked:
        shapes (sum T, obs_dim) and (sum T, act_dim)."""
        obs, act = [], []
        want = None if seeds is None else set(int(s) for s in seeds)
        for ep in self.episodes():
            if want is not None and ep.seed not in want:
                continue
            obs.append(ep.observations[:-1])
            act.append(ep.actions)
        if not obs:
            return (np.zeros((0, self.meta.obs_dim), np.float32),
                    np.zeros((0, self.meta.act_dim), np.float32))
        return np.concatenate(obs), np.concatenate(act)

    def summary(self) -> dict[str, Any]:
        eps = list(self.episodes(successful_only=False))
        ok = [e for e in eps if e.success]
        statuses: dict[str, int] = {}
        for e in eps:
            statuses[e.status] = statuses.get(e.status, 0) + 1
        return {
            "env_id": self.meta.env_id, "episodes": len(eps), "successful": len(ok),
            "steps": int(sum(e.steps for e in ok)), "statuses": statuses,
        }


def load_demos(root: str | Path) -> Dataset:
    """Open a demos dataset directory.

    Raises:
        ValueError: no ``dataset.json`` there, or another format.
    """
    return Dataset(root)
