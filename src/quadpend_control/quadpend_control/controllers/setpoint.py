"""The attitude setpoint the outer loop (MPC or PD-PD) sends the inner PD every tick (paper Figs. 3-4)."""

from typing import NamedTuple


class AttitudeSetpoint(NamedTuple):
    """Desired thrust and attitude for one tick (immutable; a named tuple because the outer loops build
    one per tick, and a tuple is built in a third of the time of a frozen dataclass).

    Attributes
    ----------
    thrust_n : float
        Collective thrust the outer loop wants along the world vertical (N). The inner PD divides it by
        ``cos(roll) cos(pitch)`` (tilt compensation). Ignored by the inner PD when ``has_z_reference`` is
        true: then the inner z loop computes the thrust, and ``thrust_n`` only reports the outer loop's
        thrust estimate (the ``U1`` of paper Eq. 23 for the PD-PD).
    roll_rad, pitch_rad, yaw_rad : float
        Desired Z-Y-X Euler angles φ_d, θ_d, ψ_d (rad).
    has_z_reference : bool
        True when the inner z loop of paper Eq. 12 shall hold ``z_ref_m`` (PD-PD); false when the outer loop
        commands the thrust directly (MPC, whose input is ``U1 - U1_hover``).
    z_ref_m, z_rate_ref_m_s, z_accel_ref_m_s2 : float
        Altitude reference z_d (m), its rate (m/s) and acceleration (m/s², feed-forward); zero when unused.
    """

    thrust_n: float
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    has_z_reference: bool
    z_ref_m: float
    z_rate_ref_m_s: float
    z_accel_ref_m_s2: float
