"""The demonstration dataset format (``trackleg-demos``, version 2).

A dataset is a directory::

    DIR/
      dataset.json            # what every episode shares (see DatasetMeta)
      manifest.jsonl          # one line per episode file: {"file", "sha256", "bytes"}
      ep-00000000.npz         # one file per episode, named by its seed
      ep-00000001.npz
      ...

The manifest is appended to (by the generating process, after a worker has
written a file), so an interrupted append loses at most its own line. A
resumed run verifies every file against it (:func:`verify_episode`): a file
whose checksum differs, or that has no line and does not read back whole, is
deleted and made again. Loading checks the checksum too, and every loading
error names the file.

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
observations       (T+1, O) float32 what the tracking env returned (reset, then each
                                    step), stepped with ``actions`` from the start
actions            (T, nu) float32  normalized actions in [-1, 1] (mean planned
                                    control over each control period / limits)
rewards            (T,) float64     the env's rewards
terminations       (T,) bool        the env's ``terminated`` (the episode ends at the
truncations        (T,) bool        first True of either: where the env ends it)
info_<key>         (T+1,)           the env's scalar infos (reset info first):
                                    ``is_success``, ``failure`` ("" = none), ``mode``,
                                    ``t``, ``reward_<term>``, ``action_clipped``, ...
ref_q, ref_v       (T+1, nq)        the plan sampled at the env times
ref_u              (T, nu)          the physical controls behind ``actions``
=================  ===============  ================================================

Version 1 files (observations of the plan's interpolant, no rewards) still
load; their ``rewards`` etc. are empty.

A failed plan is stored too (``success`` False, the trajectory arrays with
length 0), so failures are counted and never silently dropped; the loader
skips them unless asked.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import re
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "FORMAT", "FORMAT_VERSION", "DatasetMeta", "Episode", "Dataset",
    "episode_path", "write_episode", "write_meta", "read_meta", "load_demos", "existing_seeds",
    "clean_stale", "file_sha256", "record_checksum", "read_manifest", "verify_episode", "DatasetError",
    "export_minari", "default_minari_id", "check_minari_target",
]

FORMAT = "trackleg-demos"
FORMAT_VERSION = 2
MANIFEST = "manifest.jsonl"


class DatasetError(ValueError):
    """A dataset file that cannot be used; the message names the file."""
_EP_RE = re.compile(r"^ep-(\d{8,})\.npz$")
_TRAJ_KEYS = ("t", "observations", "actions", "ref_q", "ref_v", "ref_u", "rewards", "terminations",
              "truncations")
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
    def from_json(cls, text: str) -> DatasetMeta:
        d = json.loads(text)
        if d.get("format") != FORMAT:
            raise ValueError(f"not a {FORMAT} dataset (format={d.get('format')!r})")
        if int(d.get("version", 0)) > FORMAT_VERSION:
            raise ValueError(f"dataset version {d['version']} is newer than {FORMAT_VERSION}")
        for k in ("coordinates", "actuators", "effort_limits"):
            d[k] = tuple(d[k])
        known = {f.name for f in dataclasses.fields(cls)}
        return cls(**{k: v for k, v in d.items() if k in known})

    def compatible(self, other: DatasetMeta) -> bool:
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
    rewards: np.ndarray = field(default_factory=lambda: np.zeros(0))
    terminations: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))
    truncations: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))
    infos: Mapping[str, np.ndarray] = field(default_factory=dict)

    @property
    def has_transitions(self) -> bool:
        """Whether the file holds the env's own transitions (format 2)."""
        return self.rewards.shape[0] == self.actions.shape[0] and self.actions.shape[0] > 0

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
        elif k in ("terminations", "truncations"):
            arrays[k] = np.asarray(v, dtype=bool)
        elif k in ("observations", "actions"):
            arrays[k] = np.asarray(v, dtype=np.float32)
        else:
            arrays[k] = np.asarray(v, dtype=np.float64)
    for k, v in (data.get("infos") or {}).items():
        a = np.asarray(v)
        if a.dtype == object:
            raise ValueError(f"episode {data['seed']}: info {k!r} is not a plain array")
        arrays[f"info_{k}"] = a
    if arrays["success"]:
        T = arrays["actions"].shape[0]
        checks = {"t": T + 1, "observations": T + 1, "ref_q": T + 1, "ref_v": T + 1, "ref_u": T}
        if arrays["rewards"].shape[0]:
            checks.update(rewards=T, terminations=T, truncations=T)
            checks.update({k: T + 1 for k in arrays if k.startswith("info_")})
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
        old = read_meta(root)
        if not old.compatible(meta):
            raise ValueError(
                f"{root} already holds a dataset of {old.env_id} (dt {old.dt}, obs {old.obs_dim}, "
                f"kwargs {dict(old.env_kwargs)}); it does not match {meta.env_id} (dt {meta.dt}, obs "
                f"{meta.obs_dim}, kwargs {dict(meta.env_kwargs)}): use another --out"
            )
    _atomic_write(path, lambda f: f.write(meta.to_json().encode()))
    return path


def read_meta(root: str | Path) -> DatasetMeta:
    """The :class:`DatasetMeta` of a dataset directory.

    Raises:
        DatasetError: no ``dataset.json``, or one that is not a demos dataset's (named).
    """
    path = Path(root) / "dataset.json"
    if not path.is_file():
        raise DatasetError(f"{root} is not a demos dataset: no dataset.json")
    try:
        return DatasetMeta.from_json(path.read_text())
    except (ValueError, KeyError, TypeError, UnicodeDecodeError, OSError) as e:
        raise DatasetError(f"{path}: not a readable {FORMAT} dataset.json ({type(e).__name__}: {e})") from e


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
    """Read one episode file; every failure is a :class:`DatasetError` naming it."""
    try:
        with np.load(path, allow_pickle=False) as z:
            d = {k: z[k] for k in z.files}
        infos = {k[5:]: d[k] for k in d if k.startswith("info_")}
        empty = np.zeros(0)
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
            rewards=d.get("rewards", empty), terminations=d.get("terminations", empty.astype(bool)),
            truncations=d.get("truncations", empty.astype(bool)), infos=infos,
        )
    except DatasetError:
        raise
    except Exception as e:  # noqa: BLE001 - zipfile, numpy, JSON and key errors alike: name the file
        raise DatasetError(f"{path}: damaged or foreign episode file ({type(e).__name__}: {e}); delete it "
                           "and run the same `trackleg demos` command again to make it anew") from e


# ------------------------------------------------------------------ checksums
def file_sha256(path: str | Path) -> str:
    """The SHA-256 of a file (hex)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def record_checksum(root: str | Path, path: str | Path, sha256: str | None = None) -> None:
    """Append the checksum line of an episode file to the manifest (one
    writer: the generating process)."""
    path = Path(path)
    line = json.dumps({"file": path.name, "sha256": sha256 or file_sha256(path),
                       "bytes": path.stat().st_size}) + "\n"
    with open(Path(root) / MANIFEST, "a", encoding="utf-8") as f:
        f.write(line)
        f.flush()
        os.fsync(f.fileno())


def read_manifest(root: str | Path) -> dict[str, dict]:
    """``{file name: {"sha256", "bytes"}}``; the last line for a file wins;
    a torn last line (an interrupted append) is ignored."""
    path = Path(root) / MANIFEST
    out: dict[str, dict] = {}
    if not path.is_file():
        return out
    for line in path.read_text(encoding="utf-8", errors="replace").splitlines():
        try:
            d = json.loads(line)
            out[str(d["file"])] = {"sha256": str(d["sha256"]), "bytes": int(d["bytes"])}
        except (ValueError, KeyError, TypeError):
            continue
    return out


def verify_episode(root: str | Path, seed: int, manifest: Mapping[str, dict] | None = None) -> str | None:
    """None if the episode file of ``seed`` is sound, else what is wrong.

    Sound: its size and SHA-256 match its manifest line; a file without a
    line (its writer's run was killed before the line) must read back whole
    (then its line is added).
    """
    path = episode_path(root, seed)
    man = read_manifest(root) if manifest is None else manifest
    try:
        size = path.stat().st_size
    except OSError as e:
        return f"cannot be read ({e})"
    rec = man.get(path.name)
    if rec is not None:
        if size != rec["bytes"]:
            return f"has {size} bytes, the manifest says {rec['bytes']}"
        if file_sha256(path) != rec["sha256"]:
            return "does not match its SHA-256 in the manifest"
        return None
    try:
        _read_episode(path)
    except DatasetError as e:
        return str(e).split(": ", 1)[-1]
    record_checksum(root, path)
    return None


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
        self._manifest = read_manifest(self.root)

    def __len__(self) -> int:
        return len(self.seeds)

    def episode(self, seed: int) -> Episode:
        """The episode of ``seed``, checked against its manifest checksum.

        Raises:
            DatasetError: no such episode, or a damaged file (named).
        """
        p = episode_path(self.root, seed)
        if not p.is_file():
            raise DatasetError(f"{self.root} has no episode for seed {seed}")
        rec = self._manifest.get(p.name)
        if rec is not None and (p.stat().st_size != rec["bytes"] or file_sha256(p) != rec["sha256"]):
            raise DatasetError(f"{p}: does not match its checksum in {self.root / MANIFEST} (damaged); "
                               "run the same `trackleg demos` command again to make it anew")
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


# ------------------------------------------------------------------ Minari
def default_minari_id(env_id: str) -> str:
    """``trackleg/<Name>/expert-v0`` for ``TrackLeg/<Name>-v0``."""
    m = re.match(r"^TrackLeg/(.+)-v\d+$", env_id)
    return f"trackleg/{m.group(1) if m else env_id.replace('/', '-')}/expert-v0"


def check_minari_target(dataset_id: str) -> None:
    """Raise ValueError unless a Minari dataset ``dataset_id`` can be written
    (Minari and h5py installed, the id free): checked before the work."""
    try:
        import h5py  # noqa: F401
        import minari
    except ImportError as e:
        raise ValueError(f"the Minari export needs minari and h5py ({e}): pip install 'trackleg-gym[minari]'") from e
    if dataset_id in minari.list_local_datasets():
        raise ValueError(f"Minari dataset {dataset_id!r} exists already; delete it "
                         f"(minari.delete_dataset({dataset_id!r})) or choose another --dataset-id")


def export_minari(demos, dataset_id: str | None = None, *, description: str | None = None,
                  author: str | None = None):
    """Write a demos dataset's transitions as a Minari dataset (HDF5).

    Each successful episode with the env's own transitions (format 2)
    becomes a Minari episode: observations (T+1), actions, rewards,
    terminations, truncations and infos (T+1, reset info first), with the
    reset ``options`` that reproduce it in ``dataset.recover_environment()``
    (``{"reference": {t, q, v, u, mode}, "state": {q, v, mode}, "noise": 0}``)
    and its seed. The metadata names the env spec (Minari's own ``env_spec``),
    the expert settings (``trackleg_expert``), the env arguments and the
    package version (``trackleg_version``).

    The episodes are handed to Minari's storage directly
    (``minari.create_dataset_from_buffers``), so neither this nor loading
    needs Minari's ``DataCollector`` and its jax dependency.

    Args:
        demos: a demos directory or :class:`Dataset`.
        dataset_id: Minari id (default :func:`default_minari_id`); written
            under Minari's datasets root (``MINARI_DATASETS_PATH``).
        description, author: Minari metadata.

    Returns:
        The ``minari.MinariDataset``.

    Raises:
        ValueError: Minari is not installed, the id exists already, or the
            dataset holds no episode with transitions (an old format-1 one).
    """
    import gymnasium as gym

    import trackleg_gym  # noqa: F401

    ds = demos if isinstance(demos, Dataset) else load_demos(demos)
    dataset_id = dataset_id or default_minari_id(ds.meta.env_id)
    check_minari_target(dataset_id)
    import minari
    from minari.data_collector.episode_buffer import EpisodeBuffer
    buffers = []
    for ep in ds.episodes():
        if not ep.has_transitions:
            continue
        keep = np.ones(ep.plan_t.size, bool)
        keep[:-1] = np.diff(ep.plan_t) > 1e-12
        mode0 = str(ep.plan_mode[0])
        options = {"reference": {"t": ep.plan_t[keep] - ep.plan_t[0], "q": ep.plan_q[keep],
                                 "v": ep.plan_v[keep], "u": ep.plan_u[keep], "mode": mode0},
                   "state": {"q": ep.start_q, "v": ep.start_v, "mode": mode0}, "noise": 0.0}
        infos = {k: (list(map(str, v)) if v.dtype.kind in "US" else np.asarray(v))
                 for k, v in ep.infos.items()}
        buffers.append(EpisodeBuffer(id=len(buffers), seed=int(ep.seed), options=options,
                                     observations=ep.observations, actions=ep.actions,
                                     rewards=np.asarray(ep.rewards, float),
                                     terminations=np.asarray(ep.terminations, bool),
                                     truncations=np.asarray(ep.truncations, bool), infos=infos))
    if not buffers:
        raise ValueError(f"{ds.root}: no successful episode with the env's transitions (a format-1 "
                         "dataset has none: make it again with `trackleg demos`)")
    spec = gym.make(ds.meta.env_id, **dict(ds.meta.env_kwargs)).spec
    try:
        from importlib.metadata import version

        pkg = version("trackleg-gym")
    except Exception:  # noqa: BLE001 - not installed as a distribution
        pkg = "unknown"
    out = minari.create_dataset_from_buffers(
        dataset_id=dataset_id, buffer=buffers, env=spec,
        algorithm_name="trackleg planner expert (direct collocation, tracking env replay)",
        author=author or "trackleg-gym", eval_env=spec, description=description or (
            f"Expert demonstrations of {ds.meta.env_id}: each episode is a collocation plan to a drawn goal, "
            "its actions replayed through the tracking env (whose reference is the plan)."),
        requirements=[f"trackleg-gym=={pkg}"] if pkg != "unknown" else None)
    out.storage.update_metadata({
        "trackleg_version": pkg,
        "trackleg_expert": json.dumps(dict(ds.meta.planner), sort_keys=True, default=_json_default),
        "trackleg_env_kwargs": json.dumps(dict(ds.meta.env_kwargs), sort_keys=True, default=_json_default),
        "trackleg_source": str(ds.root),
    })
    return minari.load_dataset(dataset_id)
