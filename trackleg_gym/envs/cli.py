"""``trackleg render ENV_ID --policy random|zero|pd|PATH --out FILE.gif``:
an animation of one rollout of an environment.

``--policy``: ``random`` (uniform actions from the env's action space, seeded),
``zero``, ``pd`` (the scripted :class:`~trackleg_gym.envs.controllers.GoalPD`
of the single-body tasks), or a path: an ``.npy``/``.npz`` file of actions
(steps x actuators, normalized; key ``actions`` in an ``.npz``) replayed open
loop, or a policy file, read by the loader the training layer registers
(:func:`set_policy_loader`; this layer does not import training).
``--reference FILE.npz`` makes it a tracking rollout (the ghost shows the
reference).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

__all__ = ["load_policy", "register", "run_render", "set_policy_loader"]


def register(subparsers) -> None:
    """Add the ``render`` subcommand."""
    p = subparsers.add_parser(
        "render",
        help="write a GIF of a rollout of a TrackLeg environment",
        description="Roll out a policy in a TrackLeg environment and write an animated GIF.",
    )
    p.add_argument("env_id", help="environment id, e.g. TrackLeg/TrackedEllipse-v0")
    p.add_argument("--policy", default="random",
                   help="random | zero | pd | PATH (.npy/.npz actions, or a policy file)")
    p.add_argument("--out", required=True, help="output GIF path")
    p.add_argument("--seed", type=int, default=0, help="reset seed (default 0)")
    p.add_argument("--steps", type=int, default=None,
                   help="at most this many steps (default: to the episode's end)")
    p.add_argument("--fps", type=float, default=None, help="frames per second (default 1/dt)")
    p.add_argument("--width", type=int, default=480, help="frame width, pixels (default %(default)s)")
    p.add_argument("--height", type=int, default=270, help="frame height, pixels (default %(default)s)")
    p.add_argument("--reference", default=None,
                   help="reference trajectory .npz (t, q, v, u[, mode]): a tracking rollout, the ghost "
                        "shows the reference; needed by policies trained on the tracking env")
    p.set_defaults(func=_main)


_POLICY_LOADER = None  # path -> policy; a higher layer (training) registers it


def set_policy_loader(loader) -> None:
    """Register the reader of policy files (``path -> policy`` with ``predict``
    or ``__call__``). The training layer registers its ``load_policy``: this
    layer renders policies without importing the layer that makes them."""
    global _POLICY_LOADER
    if loader is not None and not callable(loader):
        raise TypeError(f"policy loader {loader!r} is not accepted: need a callable path -> policy or None")
    _POLICY_LOADER = loader


def load_policy(spec: str, env):
    """A callable ``obs -> action`` from a ``--policy`` value."""
    if spec == "random":
        space = env.action_space
        return lambda obs: space.sample()
    if spec == "zero":
        nu = env.action_space.shape[0]
        return lambda obs: np.zeros(nu, np.float32)
    if spec == "pd":
        from .controllers import GoalPD

        return GoalPD(env)
    path = Path(spec)
    if not path.exists():
        raise ValueError(f"--policy {spec!r} is not random, zero, pd or an existing file")
    if path.suffix in (".npy", ".npz"):
        data = np.load(path)
        acts = data["actions"] if path.suffix == ".npz" else data
        acts = np.asarray(acts, np.float32)
        nu = env.action_space.shape[0]
        if acts.ndim != 2 or acts.shape[1] != nu:
            raise ValueError(f"actions in {spec} have shape {acts.shape}; need (steps, {nu})")
        it = iter(acts)
        return lambda obs: next(it, np.zeros(nu, np.float32))
    if _POLICY_LOADER is None:
        raise ValueError(f"--policy {spec}: reading policy files needs the training layer, which registers "
                         "its reader with set_policy_loader() (the trackleg command does; or call "
                         "training.cli.register_policy_loader())")
    pol = _POLICY_LOADER(str(path))
    need = getattr(getattr(pol, "config", None), "obs_dim", None)
    have = env.observation_space.shape[0]
    if need is not None and need != have:
        tracking = bool(dict(getattr(pol, "env_kwargs", {}) or {}).get("tracking"))
        hint = (" it was trained on the tracking env: pass --reference FILE.npz (a plan, e.g. the .npz of "
                "`trackleg plan TASK --out DIR`)" if tracking and not env.unwrapped.core.tracking else "")
        raise ValueError(f"--policy {spec}: the policy observes {need} values, the env gives {have}; "
                         + (hint.strip() if hint else "another env or other env arguments?"))
    if hasattr(pol, "predict"):
        return lambda obs: np.asarray(pol.predict(obs, deterministic=True)[0], np.float32)
    if callable(pol):
        return lambda obs: np.asarray(pol(obs), np.float32)
    raise ValueError(f"{spec}: the policy loader returned {type(pol).__name__}, not a policy")


def run_render(env_id: str, policy: str, out, seed: int = 0, steps: int | None = None,
               fps: float | None = None, width: int = 480, height: int = 270,
               reference: str | None = None) -> dict:
    """Roll out and write the GIF. Returns a summary dict."""
    import gymnasium as gym

    import trackleg_gym

    if steps is not None and steps < 1:
        raise ValueError(f"--steps {steps} is not accepted: need >= 1")
    kw = {"render_mode": "rgb_array", "width": width, "height": height}
    if reference is not None:
        kw["reference"] = reference
    try:
        env = gym.make(env_id, **kw)
    except gym.error.Error as e:
        raise ValueError(f"unknown environment {env_id!r} ({e}); try one of "
                         f"{list(trackleg_gym.envs.ENV_IDS)}") from e
    act = load_policy(policy, env)
    env.action_space.seed(seed)
    obs, info = env.reset(seed=seed)
    frames = [env.render()]
    total, n, end = 0.0, 0, "running"
    limit = steps if steps is not None else 10**9
    while n < limit:
        obs, r, term, trunc, info = env.step(act(obs))
        total += float(r)
        n += 1
        frames.append(env.render())
        if term or trunc:
            end = "success" if info["is_success"] else (info["failure"] or "time limit")
            break
    fps = fps or env.metadata["render_fps"]
    env.close()
    out = Path(out)
    if out.suffix.lower() != ".gif":
        raise ValueError(f"--out {str(out)!r} is not accepted: need a .gif file name")
    out.parent.mkdir(parents=True, exist_ok=True)
    from PIL import Image

    ims = [Image.fromarray(f) for f in frames]
    from ..render import _atomic_save  # atomic, and the file mode follows the umask

    _atomic_save(out, lambda tmp: ims[0].save(tmp, format="GIF", save_all=True, append_images=ims[1:],
                                              duration=int(round(1000 / fps)), loop=0), ".gif")
    return {"steps": n, "return": total, "end": end, "frames": len(frames), "out": str(out)}


def _main(args: argparse.Namespace) -> int:
    s = run_render(args.env_id, args.policy, args.out, seed=args.seed, steps=args.steps, fps=args.fps,
                   width=args.width, height=args.height, reference=args.reference)
    print(f"{args.env_id}: {s['steps']} steps, return {s['return']:.3f}, end: {s['end']}; "
          f"wrote {s['out']} ({s['frames']} frames)")
    return 0
