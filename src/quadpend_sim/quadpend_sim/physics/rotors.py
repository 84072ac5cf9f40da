"""Rotor map and allocation (paper Eq. 3 with the pitch-torque sign fixed).

Geometry implied by the map (body frame, "+" configuration, arm length l): rotor 1 at +x (front),
rotor 2 at -y (right), rotor 3 at -x (back), rotor 4 at +y (left). Rotors 1 and 3 produce a yaw reaction
torque of ``-d Omega^2`` and rotors 2 and 4 ``+d Omega^2``::

    U1 = b (O1^2 + O2^2 + O3^2 + O4^2)     collective thrust along body +z (N)
    U2 = l b (O4^2 - O2^2)                 roll torque about body +x (N m)
    U3 = l b (O3^2 - O1^2)                 pitch torque about body +y (N m)
    U4 = d (-O1^2 + O2^2 - O3^2 + O4^2)    yaw torque about body +z (N m)

The paper prints ``U3 = l b (-O1^2 - O3^2)``, which is not a torque (it is minus a thrust times l, never
changes sign); the difference above follows from the geometry: a faster back rotor (3) pitches the nose
down (+theta about +y), tilting the thrust toward +x, as Eq. 4's ``x'' = cos(phi) sin(theta) U1 / m`` needs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from quadpend_sim.errors import ConfigError
from quadpend_sim.physics import kernels
from quadpend_sim.settings.schema import VehicleParams


def rotor_map_matrix(params: VehicleParams) -> np.ndarray:
    """The 4x4 matrix A of ``U = A Omega^2`` (Eq. 3, corrected), rows U1..U4, columns rotors 1..4."""
    b, d, lb = (
        params.thrust_coefficient_n_s2,
        params.drag_coefficient_n_m_s2,
        params.arm_length_m * params.thrust_coefficient_n_s2,
    )
    return np.array(
        [
            [b, b, b, b],
            [0.0, -lb, 0.0, lb],
            [-lb, 0.0, lb, 0.0],
            [-d, d, -d, d],
        ]
    )


def inputs_from_rotor_speeds_sq(rotor_speeds_sq: np.ndarray, params: VehicleParams) -> np.ndarray:
    """``U = [U1, U2, U3, U4]`` from the squared rotor speeds (rad^2/s^2), Eq. 3 corrected, shape (4,)."""
    o1, o2, o3, o4 = np.asarray(rotor_speeds_sq, dtype=float).tolist()
    b, d, arm = params.thrust_coefficient_n_s2, params.drag_coefficient_n_m_s2, params.arm_length_m
    return np.array(
        [b * (o1 + o2 + o3 + o4), arm * b * (o4 - o2), arm * b * (o3 - o1), d * (-o1 + o2 - o3 + o4)]
    )


def rotor_speeds_sq_from_inputs(inputs: np.ndarray, params: VehicleParams) -> np.ndarray:
    """Exact inverse of Eq. 3 (corrected): squared rotor speeds (rad^2/s^2) for ``U``, unclipped, shape (4,).

    ``O1^2 = U1/4b - U3/2lb - U4/4d``, ``O2^2 = U1/4b - U2/2lb + U4/4d``,
    ``O3^2 = U1/4b + U3/2lb - U4/4d``, ``O4^2 = U1/4b + U2/2lb + U4/4d``.
    """
    u1, u2, u3, u4 = np.asarray(inputs, dtype=float).tolist()
    return np.array(
        kernels.rotor_inverse(
            u1,
            u2,
            u3,
            u4,
            params.thrust_coefficient_n_s2,
            params.drag_coefficient_n_m_s2,
            params.arm_length_m,
        )
    )


@dataclass(frozen=True)
class Allocation:
    """Result of :meth:`RotorAllocator.allocate`.

    Attributes
    ----------
    rotor_speeds_sq : ndarray, shape (4,)
        Squared rotor speeds after clipping (rad^2/s^2).
    applied_inputs : ndarray, shape (4,)
        ``U`` recomputed from the clipped speeds with the rotors' thrust coefficient: what the plant actually
        receives (N, N m, N m, N m).
    saturated : bool
        True when the collective-thrust clip or any per-rotor clip changed the command.
    """

    rotor_speeds_sq: np.ndarray
    applied_inputs: np.ndarray
    saturated: bool


class RotorAllocator:
    """``U -> Omega^2`` allocation with saturation, constants precomputed for the per-tick path.

    Order: the collective thrust is clipped to ``[0, max_thrust_n]`` first, then ``Omega^2 = A^-1 U`` is
    clipped per rotor to ``[0, max_thrust_n / (4 b)]`` (each rotor's share of the thrust limit: a motor-speed
    limit), and the applied ``U`` is recomputed from the clipped speeds.

    Parameters
    ----------
    params : VehicleParams
        The vehicle whose ``b``, ``d`` and limits the command is allocated with.
    thrust_coefficient_scale : float
        Model mismatch of the simulated rotors (docs/physics.md, section 9): they give
        ``b_rotor = scale * b`` of thrust per ``Omega^2``, so the applied ``U1, U2, U3`` are those of the
        clipped speeds at ``b_rotor`` (``U4``, from ``d``, is unchanged). 1 for a controller's allocation.
    """

    def __init__(self, params: VehicleParams, thrust_coefficient_scale: float = 1.0) -> None:
        if not 0.0 < thrust_coefficient_scale < math.inf:
            raise ConfigError(
                f"thrust_coefficient_scale must be a finite number > 0, got {thrust_coefficient_scale!r}"
            )
        self._params = params
        self.max_rotor_speed_sq = params.max_thrust_n / (4.0 * params.thrust_coefficient_n_s2)
        #: thrust per Omega^2 of the rotors the allocation drives (N s^2)
        self.rotor_thrust_coefficient_n_s2 = thrust_coefficient_scale * params.thrust_coefficient_n_s2
        #: the rotor constants in the kernels' layout (``layout.R_*`` of quadpend_sim.physics), shared with the tick
        self.packed = np.array([params.thrust_coefficient_n_s2, params.drag_coefficient_n_m_s2,
                                params.arm_length_m, params.max_thrust_n, self.max_rotor_speed_sq,
                                params.motor_time_constant_s, self.rotor_thrust_coefficient_n_s2])

    def allocate(self, inputs: np.ndarray) -> Allocation:
        """Allocate the commanded ``[U1, U2, U3, U4]`` (finite values expected; the plant checks them).

        The same compiled allocation as the plant's tick (``kernels.allocate_into``).
        """
        command = np.ascontiguousarray(inputs, dtype=float)
        if command.shape != (4,):
            raise ValueError(f"inputs must have shape (4,), got {command.shape}")
        omega_sq = np.empty(4)
        applied = np.empty(4)
        saturated = kernels.allocate_into(self.packed, command, omega_sq, applied)
        return Allocation(omega_sq, applied, bool(saturated))
