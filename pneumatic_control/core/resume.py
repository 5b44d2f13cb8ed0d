"""Re-entry to the reference after an outage (bumpless restart, issue 7 point 5).

While a controller is stopped, killed or starved, the valve is at 0 V (the plant's watchdog) and
the piston stays where it was, but the reference moves on: case 1 moves 130-190 mm in a 1 s
outage. A controller that resumes on the live reference sees that whole error at once; the PID
then drives the valve to its limit and its catch-up overshoots into the end stop (measured: the
-250 mm stop at 1.6 m/s).

:class:`ResumeBlend` gives the controller, for ``duration`` s after the resume, the reference

    r_b(t) = r(t) + d (1 - S(x)),   x = (t - t_r) / duration,   d = y(t_r) - r(t_r),

with S the septic smoothstep of :mod:`pneumatic_control.core.trajectories` (and its derivatives,
which the BSMC uses: r_b' = r' - d S'(x) / duration, and so on). At the resume r_b equals the
measured position, so the error starts at 0; after ``duration`` it is the reference itself. The
peak speed the blend adds is ``2.1875 |d| / duration`` (S' peaks at 35/16).

A blend starts only if ``|d|`` exceeds ``min_offset``: at the start of a nominal run (the piston at
the reference) nothing changes, so a lockstep graph run still equals the offline loop exactly.
"""
from __future__ import annotations

import math

from pneumatic_control.core.trajectories import smoothstep
from pneumatic_msgs_py.samples import Reference

#: Defaults of controller_node's ``resume_after`` (a sample more than this many periods after the
#: previous answered one is a resume), ``resume_blend`` (s, :class:`ResumeBlend`) and
#: ``hold_after`` (samples, :class:`ValveHold`); test/ros/graph_checks.py models the same.
RESUME_AFTER = 3
RESUME_BLEND_S = 0.7
HOLD_AFTER = 5


class ResumeBlend:
    """Blends from the measured position into the reference after a resume (module docstring).

    Args:
        duration: s over which the offset decays to 0 (0 = never blend).
        min_offset: |measured - reference| at the resume below which no blend starts, m.
    """

    def __init__(self, *, duration: float = RESUME_BLEND_S, min_offset: float = 0.001) -> None:
        if not (math.isfinite(duration) and duration >= 0.0):
            raise ValueError(f"blend duration must be finite and >= 0 s, got {duration}")
        if not (math.isfinite(min_offset) and min_offset >= 0.0):
            raise ValueError(f"blend min_offset must be finite and >= 0 m, got {min_offset}")
        self.duration = float(duration)
        self.min_offset = float(min_offset)
        self.blends = 0  #: blends started
        smoothstep(0.5)  # compile the kernel now: its first call took 0.4 s, at the resume
        self.reset()

    def reset(self) -> None:
        """No blend in progress."""
        self._t0: float | None = None
        self._offset = 0.0

    @property
    def active(self) -> bool:
        return self._t0 is not None

    def start(self, t: float, position: float, ref: Reference, *, count: bool = True) -> bool:
        """At a resume (time ``t``, s; measured ``position``, m): start a blend if the piston is
        more than ``min_offset`` from ``ref``; returns whether one started (counted in
        :attr:`blends` unless ``count`` is false: a blend anchored again while the valve is
        held, :class:`ValveHold`)."""
        offset = float(position) - float(ref.position)
        if not (math.isfinite(t) and math.isfinite(offset)):
            raise ValueError(f"resume time and offset must be finite, got t={t}, offset={offset}")
        self.reset()
        if self.duration <= 0.0 or abs(offset) <= self.min_offset:
            return False
        self._t0, self._offset = float(t), offset
        self.blends += bool(count)
        return True

    def apply(self, t: float, ref: Reference) -> Reference:
        """The reference to control to at time ``t`` (s): ``ref`` itself when no blend runs."""
        if self._t0 is None:
            return ref
        T = self.duration
        x = (float(t) - self._t0) / T
        if x >= 1.0:
            self.reset()
            return ref
        s0, s1, s2, s3 = smoothstep(x)
        d = self._offset
        return Reference(ref.position + d * (1.0 - s0), ref.velocity - d * s1 / T,
                         ref.acceleration - d * s2 / T ** 2, ref.jerk - d * s3 / T ** 3)


class ValveHold:
    """Whether the valve applies the controller's commands, from the voltage the plant reports.

    Every measurement carries the voltage the valve holds (``applied_voltage``); in its safe state
    (watchdog tripped, emergency stop, the commands of this controller refused: a restarted
    controller before the plant takes it as the commander) that is exactly 0 V. When ``samples``
    measurements in a row report exactly 0 V while the controller's newest command was not 0 V,
    the valve is *held*: the controller must not go on controlling to the live reference (its
    error grows while the piston stands; when the valve takes its commands again it would catch
    up at full valve). While held, :meth:`update` returns True and the caller anchors the resume
    blend at the measured position every sample (it holds the piston where it is); the first
    measurement with a voltage applied again ends the hold, and the blend from the last anchor
    re-enters the reference.

    Args:
        samples: measurements in a row at 0 V that make a hold (>= 1).
    """

    def __init__(self, *, samples: int = HOLD_AFTER) -> None:
        if isinstance(samples, bool) or not isinstance(samples, int) or samples < 1:
            raise ValueError(f"hold samples must be an integer >= 1, got {samples!r}")
        self.samples = samples
        self.holds = 0  #: holds started
        self.held_samples = 0  #: samples answered while held
        self.reset()

    def reset(self) -> None:
        """No hold, no count."""
        self._zero = 0

    @property
    def held(self) -> bool:
        return self._zero >= self.samples

    def update(self, applied: float, commanded: float) -> bool:
        """One measurement: the valve's ``applied`` voltage (V) and the controller's newest
        ``commanded`` voltage (V; NaN before its first) before this sample's. Returns whether the
        valve is held (this sample included)."""
        if not math.isfinite(applied):
            raise ValueError(f"applied voltage must be finite, got {applied}")
        if applied == 0.0 and commanded != 0.0:
            self._zero += 1
            self.holds += self._zero == self.samples
        else:
            self._zero = 0
        self.held_samples += self.held
        return self.held
