"""One sample of each topic, as plain NamedTuples (no rclpy import).

The pure core (``pneumatic_sim``, ``pneumatic_control`` algorithms) exchanges these; the ROS side
turns them into messages with :mod:`pneumatic_msgs_py.topics`. All values are SI.
"""
from __future__ import annotations

from typing import NamedTuple


class Measurement(NamedTuple):
    """What the data-acquisition side reports once per sample."""

    position: float  #: encoder position of the piston, m (0 = mid-stroke, + = extension)
    pressure_1: float  #: absolute pressure, cap-side chamber, Pa
    pressure_2: float  #: absolute pressure, rod-side chamber, Pa
    applied_voltage: float  #: valve voltage held over the interval that ended at this sample, V
    #: absolute pressure at the valve's supply port, Pa; NaN = not measured (a bag recorded before
    #: the contract had the field, or a bench without a supply sensor)
    supply_pressure: float = float("nan")

    def core(self) -> tuple[float, float, float, float]:
        """The four values every sample must have finite (the supply may be NaN)."""
        return self[:4]


class Truth(NamedTuple):
    """The simulated plant's true state at the sample instant (for evaluation only)."""

    position: float  #: m
    velocity: float  #: m/s
    acceleration: float  #: m/s^2
    pressure_1: float  #: Pa
    pressure_2: float  #: Pa
    spool: float  #: valve spool position in volt-equivalent, V
    friction_force: float  #: friction acting on the piston, N (opposes motion)
    load_force: float  #: external load + disturbance force, N (opposes extension)


class Timing(NamedTuple):
    """Loop timing as the plant sees it, one per tick (answers the previous measurement)."""

    command_latency: float  #: s from publishing measurement k to receiving its command; NaN if none
    command_late: float  #: 1.0 if the command for measurement k missed tick k+1, else 0.0
    tick_lateness: float  #: s the timer callback ran after its ideal grid instant
    tick_period: float  #: s since the previous tick callback (wall clock)


class Estimate(NamedTuple):
    """ESO estimate z_hat of Eq. (12)."""

    position: float  #: z1_hat, m
    velocity: float  #: z2_hat, m/s
    acceleration: float  #: z3_hat, m/s^2
    disturbance: float  #: z4_hat, the compound disturbance xi of Eq. (10), m/s^3
    disturbance_force: float  #: lumped force p1 A1 - p2 A2 - m z3_hat - b z2_hat (F_L of Eq. 1), N


class Reference(NamedTuple):
    """Desired trajectory z1d and its derivatives at the stamp's time."""

    position: float  #: m
    velocity: float  #: m/s
    acceleration: float  #: m/s^2
    jerk: float  #: m/s^3


class Command(NamedTuple):
    """Valve command answering one measurement."""

    voltage: float  #: saturated valve voltage, V (what the valve receives)
    unsaturated_voltage: float  #: the control law's value before saturation, V
