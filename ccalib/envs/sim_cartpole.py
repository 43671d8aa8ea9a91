"""CartPole-v1 in numpy: B episodes stepped at once, bit-identical to gymnasium's env."""

from __future__ import annotations

import math

import numpy as np

from ccalib.envs.sim_numpy import NumpySim, uniform_per_seed
from ccalib.envs.specs import PARAMETERS


class BatchedCartPole(NumpySim):
    """CartPole-v1 (Barto, Sutton & Anderson 1983; gymnasium ``CartPoleEnv``), Euler steps.

    ``physics="reference"`` keeps ``polemass_length`` = 0.05 and ``total_mass`` = 1.1 at their
    nominal values whatever the shift (as ``setattr`` in the thesis code did); ``"consistent"``
    recomputes them from the shifted masses and length (docs/semantics.md#cartpole-length-shift-physics).
    """

    env_id = "CartPole-v1"
    obs_dim = 4
    n_actions = 2
    state_dim = 4
    theta_threshold = 12 * 2 * math.pi / 360
    x_threshold = 2.4

    def _derive(self, params: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        if self.physics == "consistent":
            total = params["masspole"] + params["masscart"]
            pml = params["masspole"] * params["length"]
        else:
            nom = {k: s.nominal for k, s in PARAMETERS[self.env_id].items()}
            n = params["length"].shape[0]
            total = np.full(n, nom["masspole"] + nom["masscart"])
            pml = np.full(n, nom["masspole"] * nom["length"])
        return {**params, "total_mass": total, "polemass_length": pml}

    def _initial_states(self, seeds: np.ndarray) -> np.ndarray:
        return uniform_per_seed(seeds, -0.05, 0.05, 4)

    def _dynamics(
        self, state: np.ndarray, actions: np.ndarray, p: dict[str, np.ndarray]
    ) -> tuple[np.ndarray, np.ndarray]:
        x, x_dot, theta, theta_dot = state.T
        force = np.where(actions == 1, p["force_mag"], -p["force_mag"])
        cos, sin = np.cos(theta), np.sin(theta)
        tm, pml = p["total_mass"], p["polemass_length"]
        # the operation order matches gymnasium's scalar code, so results are bit-identical
        temp = (force + pml * np.square(theta_dot) * sin) / tm
        thetaacc = (p["gravity"] * sin - cos * temp) / (
            p["length"] * (4.0 / 3.0 - p["masspole"] * np.square(cos) / tm)
        )
        xacc = temp - pml * thetaacc * cos / tm
        tau = p["tau"]
        new = np.stack(
            [
                x + tau * x_dot,
                x_dot + tau * xacc,
                theta + tau * theta_dot,
                theta_dot + tau * thetaacc,
            ],
            axis=1,
        )
        terminated = (
            (new[:, 0] < -self.x_threshold)
            | (new[:, 0] > self.x_threshold)
            | (new[:, 2] < -self.theta_threshold)
            | (new[:, 2] > self.theta_threshold)
        )
        return new, terminated

    def _observe(self, state: np.ndarray) -> np.ndarray:
        return state.astype(np.float32)

    def _rewards(self, terminated: np.ndarray) -> np.ndarray:
        return np.ones(terminated.shape[0], dtype=np.float64)
