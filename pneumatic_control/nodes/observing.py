"""The observer's per-sample rules, shared by ``eso_node`` and the bag analyser (pure, no rclpy).

The rules are the control stack's observer half (:mod:`pneumatic_control.core.stack`), so a
loop of one's own with :class:`~pneumatic_control.core.stack.ControlStack` runs what the node
runs. :class:`ObserverStream` takes the measurements that passed the input guard
(:mod:`pneumatic_control.nodes.guard`) with the gate's event and returns the estimate to publish:

* ``first`` / ``gap`` / ``restart``: the observer starts again from the measurement (at rest at
  the measured position), as after any outage (bumpless restart: never an estimate carried over a
  hole in the data);
* ``next``: one update over the nominal sample period (Eq. 12, :class:`~pneumatic_control.core.eso.ESO`);
* before either, the measured supply pressure goes into the observer's design model when it is
  usable (:class:`~pneumatic_control.core.supply.MeasuredSupply`; ``eso_node`` counts the drops);
* with adaptation, after the observer, the flow-gain estimate takes the interval that ended at
  the measurement (:class:`~pneumatic_control.core.adaptation.FlowGainEstimator`: the next
  prediction and ``controller_node``'s BSMC at this sample use it); a ``first`` / ``gap`` /
  ``restart`` sample keeps the estimate and starts a new interval. The divergence guard's reset
  does not touch it: ``controller_node`` runs the same rule on the same measurements and cannot
  see the observer's resets;
* then the divergence guard (:class:`~pneumatic_control.core.eso.DivergenceGuard`): if the
  position estimate has stayed more than ``threshold`` from the measurement for ``samples``
  samples, or the estimate is not finite, the observer is reset from the measurement and the reset
  estimate is published. Inactive in every nominal run (test_observing.py).

:func:`rerun` replays a recorded measurement stream through the same gate and rules.
"""
from __future__ import annotations

import math
from typing import Iterable, Iterator

from pneumatic_control.core.stack import ObserverHalf
from pneumatic_control.nodes.guard import NEXT, StampGate
from pneumatic_msgs_py.samples import Estimate, Measurement


class ObserverStream(ObserverHalf):
    """The observer half of the control stack (:class:`~pneumatic_control.core.stack.ObserverHalf`:
    the same rules, the same order) fed by a guarded measurement stream: the gate's event says
    whether a sample restarts the observer. Build it with :meth:`ObserverHalf.build` (``eso_node``
    does) or from its parts."""

    def step(self, meas: Measurement, event: str) -> tuple[Estimate, bool]:
        """The estimate for ``meas`` (finite; the guard has checked it) and whether the divergence
        guard reset the observer on this sample; ``event`` is the gate's (``next``: one update,
        else a start from the measurement). :attr:`supply_reason` says why the measured supply
        was not taken."""
        return self.observe(meas, restart=event != NEXT)


def rerun(stream: ObserverStream, gate: StampGate,
          samples: Iterable[tuple[int, Measurement]]) -> Iterator[tuple[int, Estimate]]:
    """``(stamp_ns, estimate)`` for each of ``samples`` that the gate and ``eso_node`` accept
    (non-finite measurements are dropped, as the node's input guard does)."""
    for stamp, meas in samples:
        if not all(map(math.isfinite, meas.core())):  # (the supply may be NaN)
            continue
        event, _ = gate.admit(stamp)
        if event is None:
            continue
        yield stamp, stream.step(meas, event)[0]
