"""Re-entry to the reference after an outage (bumpless restart, issue 7 point 5).

While a controller is stopped, killed or starved, the valve is at 0 V (the plant's watchdog) and
the piston stays where it was, but the reference moves on: case 1 moves 130-190 mm in a 1 s
outage. A controller that resumes on the live reference sees that whole error at once; the PID
then drives the valve to its limit and its catch-up overshoots into the end stop (measured: the
-250 mm stop at 1.6 m/s).

:class:`ResumeBlend` gives the controller, for ``duration`` s after the resume at ``t_r``, a
reference that starts at the measured position ``y(t_r)`` and ends on the live reference
``r(t)``; ``x = (t - t_r) / duration`` and S is the septic smoothstep of
:mod:`pneumatic_control.core.trajectories` (S, S', S'', S''' vanish at x = 0 and S', S'', S'''
at x = 1, so the blend meets both ends with its velocity, acceleration and jerk):

* after the valve's safe state (the resume's measurement reports exactly 0 V applied: a watchdog
  trip, a hold, an emergency stop; the piston was left unpowered and stands), *from rest*:

      r_b(t) = y(t_r) + S(x) (r(t) - y(t_r)),

  a weighted mean of the standing piston and the reference, so it never leaves the range they
  span (always inside the stroke) and starts with zero velocity, as the piston does; its
  derivatives are r_b' = S' g / T + S r', r_b'' = S'' g / T^2 + 2 S' r' / T + S r'',
  r_b''' = S''' g / T^3 + 3 S'' r' / T^2 + 3 S' r'' / T + S r''' with g = r - y(t_r), T the
  duration. (An offset carried along the moving reference instead, r + d (1 - S(x)), leads
  the reference of a piston that stood at 169 mm while case 1's sine came round to 50 mm,
  rising, to 214 mm, 14 mm past the sine's crest: with the stale commands of an overload the
  piston went on into its end stop.)
* after a short gap with the valve still applying the last command (the piston moving on),
  *with the reference*: r_b(t) = r(t) + d (1 - S(x)), d = y(t_r) - r(t_r): it starts with the
  reference's velocity, and the offset fades (the peak speed it adds is ``2.1875 |d| /
  duration``, S' peaking at 35/16).

After ``duration`` the reference is the live one itself.

A blend starts only if ``|y(t_r) - r(t_r)|`` exceeds ``min_offset``: at the start of a nominal run (the piston at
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
        self._anchor: float | None = None  # the standing piston's position (from rest), m

    @property
    def active(self) -> bool:
        return self._t0 is not None

    def start(self, t: float, position: float, ref: Reference, *, count: bool = True,
              at_rest: bool = False) -> bool:
        """At a resume (time ``t``, s; measured ``position``, m): start a blend if the piston is
        more than ``min_offset`` from ``ref``; returns whether one started (counted in
        :attr:`blends` unless ``count`` is false: a blend anchored again while the valve is
        held, :class:`ValveHold`). ``at_rest``: the valve was in its safe state (0 V applied), so
        the blend starts from rest and stays between the piston and the reference (module
        docstring); otherwise it carries the offset along the reference."""
        offset = float(position) - float(ref.position)
        if not (math.isfinite(t) and math.isfinite(offset)):
            raise ValueError(f"resume time and offset must be finite, got t={t}, offset={offset}")
        self.reset()
        if self.duration <= 0.0 or abs(offset) <= self.min_offset:
            return False
        self._t0, self._offset, self._anchor = float(t), offset, float(position) if at_rest else None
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
        if self._anchor is not None:  # from rest: y0 + S (r - y0)
            g = ref.position - self._anchor
            return Reference(self._anchor + s0 * g, s1 * g / T + s0 * ref.velocity,
                             s2 * g / T ** 2 + 2.0 * s1 * ref.velocity / T + s0 * ref.acceleration,
                             s3 * g / T ** 3 + 3.0 * s2 * ref.velocity / T ** 2
                             + 3.0 * s1 * ref.acceleration / T + s0 * ref.jerk)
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
