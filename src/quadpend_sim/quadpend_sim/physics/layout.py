"""Packed layouts of the plant's compiled kernels: the index of every entry of the arrays they read and write.

The kernels (:mod:`quadpend_sim.physics.numba_kernels`, called through :mod:`quadpend_sim.physics.kernels`)
take float64 arrays, not objects, so that a tick is one call with few arguments; this module names the
entries. It imports nothing but numpy, so the plant and its callers use the layouts without loading numba.

``consts`` (:data:`CONSTANTS_SIZE`): products of the vehicle parameters, indices ``C_*`` below.
``rotor`` (:data:`ROTOR_SIZE`): ``[b, d, arm, max_thrust_n, max_rotor_speed_sq, motor_time_constant_s,
b_rotor]``: the allocation inverts Eq. 3 with the nominal ``b`` and clips at its limits, the rotors turn
the clipped speeds into thrust and pitch/roll torque with ``b_rotor`` (the plant-only thrust coefficient,
docs/physics.md, section 9; equal to ``b`` without model mismatch).
``wind_model``: empty without wind, else ``[weight, cos a, sin a, mean_0..2, amplitude_0..2, omega_1..K,
phase_1..K]`` (:class:`quadpend_sim.physics.plant.WindModel`).
``wind6``: the wind forces at one instant ``[W0x, W0y, W1x, W1y, W2x, W2y]`` (N; quad, m1, m2).
``link`` (:data:`LINK_SIZE`): slices ``LINK_*`` below (N, m, m/s^2).
The plant buffer (:data:`BUFFER_ROWS` x :data:`BUFFER_WIDTH`, rows ``ROW_*``): everything one plant's tick
reads and writes, so a tick allocates nothing.
"""

from __future__ import annotations

import numpy as np

# --- consts ---------------------------------------------------------------------------------------------
C_M = 0  # quadrotor mass m (kg)
C_M1 = 1
C_M2 = 2
C_TOTAL = 3  # M = m + m1 + m2 (the same float as VehicleParams.total_mass_kg, so hover is exact)
C_L1 = 4
C_L2 = 5
C_G = 6
C_MU_L1 = 7  # (m1 + m2) L1
C_M2_L2 = 8  # m2 L2
C_MU_L1_SQ = 9  # (m1 + m2) L1^2
C_M2_L1_L2 = 10  # m2 L1 L2
C_M2_L2_SQ = 11  # m2 L2^2
C_WEIGHT = 12  # M g
C_MU_G_L1 = 13  # (m1 + m2) g L1
C_M2_G_L2 = 14  # m2 g L2
C_IXX = 15
C_IYY = 16
C_IZZ = 17
CONSTANTS_SIZE = 18

# --- rotor ----------------------------------------------------------------------------------------------
R_B = 0
R_D = 1
R_ARM = 2
R_MAX_THRUST = 3
R_MAX_ROTOR_SQ = 4
R_TAU = 5
R_B_ROTOR = 6  # thrust coefficient of the simulated rotors (N s^2); R_B is the allocation's
ROTOR_SIZE = 7

# --- wind_model -----------------------------------------------------------------------------------------
WIND_HEADER_SIZE = 9

# --- link -----------------------------------------------------------------------------------------------
LINK1_ON_QUAD = slice(0, 3)
LINK2_ON_MASS2 = slice(3, 6)
LINK_TENSION1 = 6
LINK_TENSION2 = 7
LINK_MASS1_POSITION = slice(8, 11)
LINK_MASS2_POSITION = slice(11, 14)
LINK_QUAD_ACCELERATION = slice(14, 17)
LINK_MASS1_ACCELERATION = slice(17, 20)
LINK_MASS2_ACCELERATION = slice(20, 23)
LINK_SIZE = 23

# --- integrate workspace rows and status bits -------------------------------------------------------------
WORK_ROWS = 9  # k1, k2, k3, k4, stage state, new state, stage inputs + offset, wind6, start derivative
W_NEW_STATE = 5
W_START_DERIVATIVE = 8
STATUS_SATURATED = 1
STATUS_BAD_COMMAND = 2
STATUS_NOT_FINITE = 4

# --- the plant buffer: everything one plant's tick reads and writes, so a tick is one call with 4 arguments
BUFFER_WIDTH = 24
ROW_CONSTS = 0  # consts
ROW_ROTOR = 1  # rotor (R_*), then the entries P_*
P_TIME = 8  # plant time t_k (s)
P_SUBSTEPS = 9  # RK4 steps per tick
P_EULER = 10  # 1.0: one explicit Euler step per tick
ROW_STATE = 2  # the 16-element state
ROW_ROTOR_STATE = 3  # rotor speeds squared (0:4), rotor inputs U (4:8), allocation O^2 (8:12) and U (12:16)
ROW_WORK = 4  # WORK_ROWS rows of workspace (first 16 columns)
ROW_LINK = ROW_WORK + WORK_ROWS  # link forces of the current state and rotor inputs (layout LINK_*)
BUFFER_ROWS = ROW_LINK + 1


def new_plant_buffer(consts: np.ndarray, rotor: np.ndarray, substeps: int, euler: bool) -> np.ndarray:
    """A plant buffer (``BUFFER_ROWS`` x ``BUFFER_WIDTH``) with the constants set and the time at 0."""
    buf = np.zeros((BUFFER_ROWS, BUFFER_WIDTH))
    buf[ROW_CONSTS, :CONSTANTS_SIZE] = consts
    buf[ROW_ROTOR, :ROTOR_SIZE] = rotor
    buf[ROW_ROTOR, P_SUBSTEPS] = substeps
    buf[ROW_ROTOR, P_EULER] = 1.0 if euler else 0.0
    return buf
