"""Which inputs the controller answers, in any arrival order (pure Python, no rclpy).

The controller answers sample ``k`` (stamp ``s_k``) once it holds the inputs of that sample:
the measurement stamped ``s_k`` and, for the BSMC, the estimate stamped ``s_k``. Three topics
arrive independently, so:

* measurements and estimates are cached by stamp until their sample is complete;
* the reference is looked up *for the measurement's time*: a small buffer keeps the latest
  reference samples by stamp; the sample stamped exactly ``s_k`` is used if it is there,
  otherwise the newest sample stamped before ``s_k`` is carried to ``s_k`` by its Taylor
  expansion with the derivatives it carries (position, velocity, acceleration, jerk: exact for
  polynomials up to degree 3; 5 ms ahead on a 0.25 Hz sine the error is below 1e-9 m). Only when
  the buffer is empty (start-up) does the sample wait for the first reference. With
  ``exact_reference`` the sample always waits for the reference stamped at it (lockstep runs on
  simulated time, where waiting costs no sample and the result must equal the offline loop's).
* each sample is answered once, in stamp order; inputs for a stamp at or before the last answered
  one are stale and dropped.
* the reference is carried at most ``max_extrapolation`` s (default 0.05 s, 10 samples): a sample
  whose newest earlier reference is older waits (the reference node stopped: no command is better
  than one for a guessed reference; the plant's watchdog takes the valve to 0 V).
* :meth:`SampleMatcher.reset` forgets everything (after the measurement stream restarted on a new
  time base: the previous ``last_answered`` must not make every new sample look stale).

Counters (``answered``, ``extrapolated``, ``waited``, ``stale``, ``skipped``) are reported by the
node at shutdown.
"""
from __future__ import annotations

import bisect
from typing import NamedTuple

from pneumatic_msgs_py.samples import Estimate, Measurement, Reference


def extrapolate(ref: Reference, dt: float) -> Reference:
    """``ref`` carried ``dt`` seconds ahead (or back) by its third-order Taylor expansion."""
    p, v, a, j = ref
    return Reference(p + dt * (v + dt * (a / 2.0 + dt * j / 6.0)),
                     v + dt * (a + dt * j / 2.0),
                     a + dt * j,
                     j)


class ReferenceBuffer:
    """The latest ``capacity`` reference samples by stamp (ns)."""

    def __init__(self, capacity: int = 64, *, max_extrapolation: float = 0.05) -> None:
        if capacity < 1:
            raise ValueError(f"capacity must be >= 1, got {capacity}")
        if not max_extrapolation >= 0.0:
            raise ValueError(f"max_extrapolation must be >= 0 s, got {max_extrapolation}")
        self.capacity = int(capacity)
        self.max_extrapolation_ns = int(max_extrapolation * 1e9)
        self._stamps: list[int] = []
        self._refs: dict[int, Reference] = {}

    def clear(self) -> None:
        self._stamps.clear()
        self._refs.clear()

    def __len__(self) -> int:
        return len(self._stamps)

    def add(self, stamp_ns: int, ref: Reference) -> None:
        if stamp_ns not in self._refs:
            bisect.insort(self._stamps, stamp_ns)
        self._refs[stamp_ns] = ref
        while len(self._stamps) > self.capacity:
            del self._refs[self._stamps.pop(0)]

    def at(self, stamp_ns: int) -> tuple[Reference, bool] | None:
        """``(reference at stamp_ns, exact?)``, or None when the buffer is empty or its nearest
        sample is more than ``max_extrapolation`` away."""
        ref = self._refs.get(stamp_ns)
        if ref is not None:
            return ref, True
        if not self._stamps:
            return None
        i = bisect.bisect_left(self._stamps, stamp_ns)
        base = self._stamps[i - 1] if i > 0 else self._stamps[0]
        if abs(stamp_ns - base) > self.max_extrapolation_ns:
            return None
        return extrapolate(self._refs[base], (stamp_ns - base) * 1e-9), False


class Ready(NamedTuple):
    """One complete sample to answer."""

    stamp_ns: int
    reference: Reference
    measurement: Measurement
    estimate: Estimate | None
    exact_reference: bool


class SampleMatcher:
    """Caches the controller's inputs and releases each sample once it is complete.

    Args:
        needs_estimate: the controller needs the estimate of the sample (BSMC).
        capacity: how many stamps of each input are kept while waiting.
        exact_reference: answer a sample only with the reference stamped at it (never carried
            forward from an earlier one).
    """

    def __init__(self, *, needs_estimate: bool, capacity: int = 64, exact_reference: bool = False) -> None:
        self.needs_estimate = bool(needs_estimate)
        self.exact_reference = bool(exact_reference)
        self.capacity = int(capacity)
        self.references = ReferenceBuffer(capacity)
        self._meas: dict[int, Measurement] = {}
        self._est: dict[int, Estimate] = {}
        self.last_answered: int | None = None
        self.answered = self.extrapolated = self.waited = self.stale = self.skipped = 0

    def reset(self) -> None:
        """Forget every input and the last answered stamp (the counters stay)."""
        self.references.clear()
        self._meas.clear()
        self._est.clear()
        self.last_answered = None

    @property
    def waiting(self) -> int:
        """Samples held, not answered yet (measurements waiting for their other inputs)."""
        return len(self._meas)

    def measurement(self, stamp_ns: int, meas: Measurement) -> list[Ready]:
        return self._add(self._meas, stamp_ns, meas)

    def estimate(self, stamp_ns: int, est: Estimate) -> list[Ready]:
        if not self.needs_estimate:
            return []
        return self._add(self._est, stamp_ns, est)

    def reference(self, stamp_ns: int, ref: Reference) -> list[Ready]:
        """Buffer a reference; releases the samples that waited for it (the first one, after the
        reference stream stopped for longer than the extrapolation limit, or, with
        ``exact_reference``, the sample of this stamp)."""
        self.references.add(stamp_ns, ref)
        if self.exact_reference:
            if self.last_answered is not None and stamp_ns <= self.last_answered:
                return []
            r = self._try(stamp_ns)
            return [] if r is None else [r]
        if not self._meas:
            return []
        out = []
        for s in sorted(self._meas):
            r = self._try(s)
            if r is not None:
                self.waited += 1
                out.append(r)
        return out

    def _add(self, cache: dict, stamp_ns: int, value: object) -> list[Ready]:
        if self.last_answered is not None and stamp_ns <= self.last_answered:
            self.stale += 1
            return []
        cache[stamp_ns] = value
        if len(cache) > self.capacity:
            del cache[min(cache)]
        r = self._try(stamp_ns)
        return [] if r is None else [r]

    def _try(self, stamp_ns: int) -> Ready | None:
        meas = self._meas.get(stamp_ns)
        est = self._est.get(stamp_ns) if self.needs_estimate else None
        if meas is None or (self.needs_estimate and est is None):
            return None
        found = self.references.at(stamp_ns)
        if found is None or (self.exact_reference and not found[1]):
            return None
        ref, exact = found
        self.answered += 1
        self.extrapolated += int(not exact)
        self.last_answered = stamp_ns
        for cache in (self._meas, self._est):
            for s in [s for s in cache if s <= stamp_ns]:
                if s < stamp_ns and cache is self._meas:
                    self.skipped += 1
                del cache[s]
        return Ready(stamp_ns, ref, meas, est, exact)
