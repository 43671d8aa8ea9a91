"""Acrobot-v1 in numpy: B episodes stepped at once, bit-identical to gymnasium's env."""

from __future__ import annotations

import numpy as np

from ccalib.envs.sim_numpy import NumpySim, uniform_per_seed


def _wrap(x: np.ndarray, m: float, big_m: float) -> np.ndarray:
    """Vectorised gymnasium ``acrobot.wrap``: repeated +-(M - m) until m <= x <= M."""
    diff = big_m - m
    while True:
        above = x > big_m
        if not above.any():
            break
        x = np.where(above, x - diff, x)
    while True:
        below = x < m
        if not below.any():
            break
        x = np.where(below, x + diff, x)
    return x


def _sq(x: np.ndarray) -> np.ndarray:
    """x**2 as C ``pow(x, 2)``, which gymnasium's scalar ``x**2`` calls; ``np.square`` (x*x)
    differs in the last bit for ~0.1 % of inputs."""
    return np.float_power(x, 2)


class BatchedAcrobot(NumpySim):
    """Acrobot-v1 (Sutton 1996; gymnasium ``AcrobotEnv``, "book" dynamics, one RK4 step of
    dt = 0.2, angle wrapping, velocity bounds). Reward -1 per step, 0 on reaching the goal."""

    env_id = "Acrobot-v1"
    obs_dim = 6
    n_actions = 3
    state_dim = 4
    dt = 0.2
    link_moi = 1.0
    max_vel_1 = 4 * np.pi
    max_vel_2 = 9 * np.pi
    torques = np.array([-1.0, 0.0, 1.0])

    def _initial_states(self, seeds: np.ndarray) -> np.ndarray:
        # gymnasium stores the initial state as float32
        return uniform_per_seed(seeds, -0.1, 0.1, 4).astype(np.float32).astype(np.float64)

    @staticmethod
    def _dsdt(s: np.ndarray, a: np.ndarray, p: dict[str, np.ndarray], moi: float) -> np.ndarray:
        """Time derivative of (theta1, theta2, dtheta1, dtheta2): (B, 4) -> (B, 4)."""
        m1, m2 = p["LINK_MASS_1"], p["LINK_MASS_2"]
        l1, lc1, lc2 = p["LINK_LENGTH_1"], p["LINK_COM_POS_1"], p["LINK_COM_POS_2"]
        i1 = i2 = moi
        g = 9.8
        theta1, theta2, dtheta1, dtheta2 = s.T
        pi = np.pi
        d1 = m1 * _sq(lc1) + m2 * (_sq(l1) + _sq(lc2) + 2 * l1 * lc2 * np.cos(theta2)) + i1 + i2
        d2 = m2 * (_sq(lc2) + l1 * lc2 * np.cos(theta2)) + i2
        phi2 = m2 * lc2 * g * np.cos(theta1 + theta2 - pi / 2.0)
        phi1 = (
            -m2 * l1 * lc2 * _sq(dtheta2) * np.sin(theta2)
            - 2 * m2 * l1 * lc2 * dtheta2 * dtheta1 * np.sin(theta2)
            + (m1 * lc1 + m2 * l1) * g * np.cos(theta1 - pi / 2)
            + phi2
        )
        ddtheta2 = (a + d2 / d1 * phi1 - m2 * l1 * lc2 * _sq(dtheta1) * np.sin(theta2) - phi2) / (
            m2 * _sq(lc2) + i2 - _sq(d2) / d1
        )
        ddtheta1 = -(d2 * ddtheta2 + phi1) / d1
        return np.stack([dtheta1, dtheta2, ddtheta1, ddtheta2], axis=1)

    def _dynamics(
        self, state: np.ndarray, actions: np.ndarray, p: dict[str, np.ndarray]
    ) -> tuple[np.ndarray, np.ndarray]:
        torque = self.torques[actions]
        dt = self.dt
        dt2 = dt / 2.0
        k1 = self._dsdt(state, torque, p, self.link_moi)
        k2 = self._dsdt(state + dt2 * k1, torque, p, self.link_moi)
        k3 = self._dsdt(state + dt2 * k2, torque, p, self.link_moi)
        k4 = self._dsdt(state + dt * k3, torque, p, self.link_moi)
        ns = state + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        ns[:, 0] = _wrap(ns[:, 0], -np.pi, np.pi)
        ns[:, 1] = _wrap(ns[:, 1], -np.pi, np.pi)
        ns[:, 2] = np.minimum(np.maximum(ns[:, 2], -self.max_vel_1), self.max_vel_1)
        ns[:, 3] = np.minimum(np.maximum(ns[:, 3], -self.max_vel_2), self.max_vel_2)
        terminated = -np.cos(ns[:, 0]) - np.cos(ns[:, 1] + ns[:, 0]) > 1.0
        return ns, terminated

    def _observe(self, state: np.ndarray) -> np.ndarray:
        s0, s1 = state[:, 0], state[:, 1]
        cols = [np.cos(s0), np.sin(s0), np.cos(s1), np.sin(s1), state[:, 2], state[:, 3]]
        return np.stack(cols, axis=1).astype(np.float32)

    def _observe_initial(self, state: np.ndarray) -> np.ndarray:
        # gymnasium's reset state is float32, so its first cos / sin are float32 operations,
        # which round differently from float64-then-cast in about 1 of 10^4 draws
        return self._observe(state.astype(np.float32))

    def _rewards(self, terminated: np.ndarray) -> np.ndarray:
        return np.where(terminated, 0.0, -1.0)
