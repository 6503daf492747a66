"""Side by side: the paper's track model (eq. 14) and the energy-consistent one.

Both tracked ellipses start at rest and get the same constant track drive (0.5 N) for
2 s, then the opposite drive for 2 s. Prints the final net position, the track
momentum I2*s_dot against the impulse of u, and the energy balance; writes
``docs/track_models.png``.

    .venv/bin/python scripts/compare_track_models.py [--out docs/track_models.png]
"""

from __future__ import annotations

import argparse

import numpy as np

from trackleg_gym import robots, sim


def run(track_model: str, u0: float = 0.5, dt: float = 0.01, T: float = 4.0):
    robot = robots.load("tracked_ellipse", track_model=track_model)
    q0, v0 = robot.default_state()
    ctrl = lambda t, q, v: np.array([u0 if t < T / 2 else -u0])  # noqa: E731
    traj = sim.rollout(robot, q0, v0, ctrl, dt=dt, duration=T)
    if traj.failure:
        raise RuntimeError(f"{track_model}: {traj.failure}")
    dyn = robot.dynamics()
    E = np.array([dyn.energy(q, v) for q, v in zip(traj.q, traj.v)])
    return robot, traj, E


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="docs/track_models.png")
    args = ap.parse_args(argv)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axs = plt.subplots(1, 4, figsize=(15, 3.4))
    for tm, style in (("paper", "-"), ("consistent", "--")):
        robot, tr, E = run(tm)
        i = {c: robot.index(c) for c in robot.coordinates}
        x = tr.q[:, i["beta"]] - tr.q[:, i["s"]]
        I2 = robot.tracks[0].track_inertia
        p = I2 * tr.v[:, i["s"]]
        print(f"{tm:>10}: x(2 s) = {x[np.searchsorted(tr.t, 2.0)]:+.4f} m, x(4 s) = {x[-1]:+.4f} m, "
              f"max |theta| = {np.abs(tr.q[:, i['theta']]).max():.4f} rad, "
              f"I2 s_dot(2 s) = {p[np.searchsorted(tr.t, 2.0)]:+.4f} N s (u t = {0.5 * 2.0:+.4f})")
        axs[0].plot(tr.t, x, style, label=tm)
        axs[1].plot(tr.t, tr.q[:, i["theta"]], style, label=tm)
        axs[2].plot(tr.t, p, style, label=tm)
        axs[3].plot(tr.t, E - E[0], style, label=tm)
    for ax, ttl in zip(axs, ["net x = beta - s (m)", "body roll theta (rad)",
                             "track momentum I2 s_dot (N s)", "energy E - E0 (J)"]):
        ax.set_title(ttl)
        ax.set_xlabel("t (s)")
        ax.grid(alpha=0.3)
        ax.legend()
    fig.suptitle("tracked ellipse, u = +0.5 N for 2 s then -0.5 N: paper (eq. 14) vs consistent kinetic energy")
    fig.tight_layout()
    fig.savefig(args.out, dpi=90)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
