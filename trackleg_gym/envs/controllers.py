"""Scripted goal controllers for the single-body tasks (tests and demos).

:class:`GoalPD` acts on observations only (it is a proper policy) and
derives its gains from the robot's parameters:

* ``WheelRamp-v0``: PD on the distance along the ramp plus the static holding
  torque ``m g r sin(alpha)``;
* ``RollingEllipse-v0``: PD on x through the rolling angle plus the gravity
  torque ``m g mu(theta)`` (paper eq. 7);
* ``TrackedEllipse-v0``: the track drive moves the centre (``x = beta - s``)
  but also tips the body (``-u`` on theta, paper eq. 18), which then rocks on
  its ellipse, so a PD on x alone leaves the body spinning in place. The gains
  are an LQR of the model linearized at rest, ``z = [x - goal, theta, xdot,
  thetadot]``: ``J thetadd = -u - k theta``, ``s_dd = u / I2``,
  ``xdot = -b thetadot - sdot``, with ``J = I + m b^2`` and
  ``k = m g dmu/dtheta(0)``; a PD on the goal and the body angle.

Position errors are clipped to ``max_error`` so a far goal gives a bounded
approach speed.
"""

from __future__ import annotations

import math

import numpy as np

from ..geometry import dmu, mu
from ..model import G as _G  # m/s^2, the model's gravity

__all__ = ["GoalPD"]


class GoalPD:
    """A goal-reaching state-feedback controller; ``policy(obs) -> action``.

    Args:
        env: a (possibly wrapped) ``TrackLeg/WheelRamp-v0``,
            ``TrackLeg/RollingEllipse-v0`` or ``TrackLeg/TrackedEllipse-v0``.
        max_error: clip of the position error, m.

    Raises:
        ValueError: another environment.
    """

    SUPPORTED = ("WheelRamp", "RollingEllipse", "TrackedEllipse")

    def __init__(self, env, max_error: float | None = None):
        core = getattr(env, "unwrapped", env).core
        name = core.task.name
        if name not in self.SUPPORTED or core.tracking:
            raise ValueError(
                f"GoalPD supports {[f'TrackLeg/{n}-v0' for n in self.SUPPORTED]} (not tracking), "
                f"not {name}"
            )
        self.name = name
        self.core = core
        names = core.obs_names
        self._i = {n: names.index(n) for n in names}
        r = core.robot
        self.limit = float(r.effort_limits[0])
        link = r.spec.links[0]
        self.m, self.inertia = link.mass, link.inertia
        if name == "WheelRamp":
            w = r.wheels[0]
            self.r = w.radius
            t = core.consts["t"]
            self.t = t
            alpha = math.atan2(t[1], t[0])
            self.hold = -self.m * _G * self.r * math.sin(alpha)  # N m that holds it on the ramp
            meff = self.m + self.inertia / self.r**2  # along-ramp inertia, kg
            wn = 3.0  # rad/s
            self.kp, self.kd = meff * wn**2, 2 * 0.9 * meff * wn  # N per m, N per m/s
            self.max_error = 1.0 if max_error is None else max_error
        elif name == "RollingEllipse":
            e = r.ellipses[0]
            self.a, self.b = e.a, e.b
            J = self.inertia + self.m * self.b**2
            wn = 3.0
            self.kp, self.kd = J * wn**2, 2 * 0.9 * J * wn  # N m per rad, N m per rad/s
            self.max_error = 0.5 if max_error is None else max_error
        else:
            from scipy.linalg import solve_continuous_are

            e = r.ellipses[0]
            b = e.b
            I2 = r.tracks[0].track_inertia
            J = self.inertia + self.m * b * b
            k = self.m * _G * float(dmu(0.0, e.a, b))
            A = np.zeros((4, 4))
            A[0, 2] = A[1, 3] = 1.0
            A[3, 1], A[2, 1] = -k / J, b * k / J
            B = np.array([[0.0], [0.0], [b / J - 1.0 / I2], [-1.0 / J]])
            Q = np.diag([4.0, 1.0, 0.1, 0.1])
            R = np.array([[1.0]])
            P = solve_continuous_are(A, B, Q, R)
            self.K = np.linalg.solve(R, B.T @ P).ravel()  # u = -K z, N
            self.max_error = 1.0 if max_error is None else max_error

    def __call__(self, obs) -> np.ndarray:
        o = np.asarray(obs, float)
        i = self._i
        if self.name == "WheelRamp":
            e = float(np.clip(o[i["goal_arc"]], -self.max_error, self.max_error))
            sdot = o[i["base_vx"]] * self.t[0] + o[i["base_vy"]] * self.t[1]
            force = self.kp * e - self.kd * sdot  # N along the ramp (up = +)
            u = self.hold - force * self.r  # a negative torque rolls the wheel up
        elif self.name == "RollingEllipse":
            th = math.atan2(o[i["sin_ellipse"]], o[i["cos_ellipse"]])
            sig = math.sqrt((self.a * math.sin(th)) ** 2 + (self.b * math.cos(th)) ** 2)
            e = float(np.clip(o[i["goal_x"]], -self.max_error, self.max_error))
            dth = -e / sig  # rolling: dx = -sigma dtheta
            u = self.m * _G * float(mu(th, self.a, self.b)) + self.kp * dth - self.kd * o[i["omega_ellipse"]]
        else:
            s, c = o[i["sin_ellipse"]], o[i["cos_ellipse"]]
            th = 0.5 * math.atan2(2 * s * c, c * c - s * s)  # the body is symmetric under +pi
            z = np.array([np.clip(-o[i["goal_x"]], -self.max_error, self.max_error), th,
                          o[i["base_vx"]], o[i["omega_ellipse"]]])
            u = -float(self.K @ z)
        return np.array([np.clip(u / self.limit, -1.0, 1.0)], np.float32)

    predict = None  # set below (SB3-style alias)


def _predict(self, obs, state=None, episode_start=None, deterministic=True):
    """SB3-style ``predict``: (action, None)."""
    return self(obs), None


GoalPD.predict = _predict
