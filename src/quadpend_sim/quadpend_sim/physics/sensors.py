"""Measurement noise model: the state plus zero-mean Gaussian noise per channel (architecture "One tick" 1).

The paper filters its measurements with a Kalman filter (Section 3.1) but gives no noise levels; the paper
configuration therefore uses zero standard deviations, and overlays set them.
"""

from __future__ import annotations

import numpy as np

from quadpend_sim.errors import InputError
from quadpend_sim.physics.dynamics import STATE_SIZE, StateIndex
from quadpend_sim.settings.schema import NoiseSettings

_I = StateIndex
#: state indices of each NoiseSettings channel
CHANNELS = {
    "position_std_m": (_I.X, _I.Y, _I.Z),
    "attitude_std_rad": (_I.ROLL, _I.PITCH, _I.YAW),
    "pendulum_angle_std_rad": (_I.THETA1, _I.THETA2),
    "velocity_std_m_s": (_I.VX, _I.VY, _I.VZ),
    "body_rate_std_rad_s": (_I.P, _I.Q, _I.R),
    "pendulum_rate_std_rad_s": (_I.THETA1_RATE, _I.THETA2_RATE),
}


class MeasurementModel:
    """Adds ``N(0, sigma_i^2)`` to each state component, ``sigma_i`` from :class:`NoiseSettings` by channel.

    Noise comes from a local ``numpy.random.default_rng(settings.seed)``, so a run is reproducible; a
    channel with ``sigma = 0`` is passed through bit-identically (no noise is drawn for it).
    """

    def __init__(self, settings: NoiseSettings) -> None:
        self.settings = settings
        sigma = np.zeros(STATE_SIZE)
        for name, indices in CHANNELS.items():
            sigma[list(indices)] = getattr(settings, name)
        self.sigma = sigma
        self._noisy = np.flatnonzero(sigma > 0.0)
        self._noisy_sigma = sigma[self._noisy]
        self.reset()

    def reset(self) -> None:
        """Restart the noise sequence from the seed."""
        self._rng = np.random.default_rng(self.settings.seed)

    def measure(self, state: np.ndarray) -> np.ndarray:
        """A noisy copy of the 16-element ``state`` (same layout and units).

        Raises
        ------
        InputError
            When ``state`` does not have shape (16,).
        """
        out = np.array(state, dtype=float)
        if out.shape != (STATE_SIZE,):
            raise InputError(f"state must have shape ({STATE_SIZE},), got {out.shape}")
        return self.measure_into(out, out)

    def measure_into(self, state: np.ndarray, out: np.ndarray) -> np.ndarray:
        """:meth:`measure` into the float64 array ``out`` of shape (16,) (``state`` may be ``out``); the
        per-tick path: without noise it only copies."""
        if out is not state:
            out[:] = state
        if self._noisy.size:
            out[self._noisy] += self._noisy_sigma * self._rng.standard_normal(self._noisy.size)
        return out
