"""The observer's per-sample rules, shared by ``eso_node`` and the bag analyser (pure, no rclpy).

:class:`ObserverStream` takes the measurements that passed the input guard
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

from pneumatic_control.core.adaptation import FlowGainEstimator
from pneumatic_control.core.eso import ESO, DivergenceGuard
from pneumatic_control.core.supply import MeasuredSupply
from pneumatic_control.nodes.guard import NEXT, StampGate
from pneumatic_msgs_py.samples import Estimate, Measurement


class ObserverStream:
    """One observer fed by a guarded measurement stream.

    Args:
        eso: the observer (its ``dt`` is the nominal sample period).
        divergence: the divergence guard (None: no guard).
    """

    def __init__(self, eso: ESO, *, divergence: DivergenceGuard | None = None,
                 supply: MeasuredSupply | None = None,
                 adaptation: FlowGainEstimator | None = None) -> None:
        self.eso = eso
        self.divergence = divergence
        self.supply = supply  #: feeds the measured supply into the observer's model (None: off)
        self.supply_reason: str | None = None  #: why the newest sample's supply was dropped, or None
        self.adaptation = adaptation  #: the flow-gain estimate of the observer's model (None: off)
        self.updates = 0  #: samples updated over one period
        self.resets = 0  #: starts from a measurement (first sample, gaps, restarts)
        self.divergence_resets = 0  #: resets asked for by the divergence guard
        self.residual = math.nan  #: newest y - z1_hat, m
        self.residual_max = 0.0  #: largest |y - z1_hat| since :meth:`take_residual_max`, m

    def step(self, meas: Measurement, event: str) -> tuple[Estimate, bool]:
        """The estimate for ``meas`` (finite; the guard has checked it) and whether the divergence
        guard reset the observer on this sample. The measured supply (if usable, see
        :class:`~pneumatic_control.core.supply.MeasuredSupply`) goes into the model first;
        :attr:`supply_reason` says why it was not."""
        self.supply_reason = None if self.supply is None else self.supply.update(meas.supply_pressure)
        if event == NEXT:
            est = self.eso.update(meas, self.eso.dt)
            self.updates += 1
        else:
            est = self._reset(meas)
            if self.adaptation is not None:
                self.adaptation.restart()
        if self.adaptation is not None:
            self.adaptation.update(meas.position, meas.pressure_1, meas.pressure_2,
                                   meas.applied_voltage, self.eso.dt)
        residual = meas.position - est.position
        diverged = False
        if self.divergence is not None and self.divergence.update(residual):
            est = self._reset(meas)
            self.divergence_resets += 1
            residual = meas.position - est.position
            diverged = True
        self.residual = residual
        if not math.isfinite(residual) or abs(residual) > self.residual_max:
            self.residual_max = abs(residual)
        return est, diverged

    def _reset(self, meas: Measurement) -> Estimate:
        self.resets += 1
        if self.divergence is not None:
            self.divergence.reset()
        return self.eso.reset(meas)

    def take_residual_max(self) -> float:
        """The largest ``|y - z1_hat|`` since the previous call, m (then starts again)."""
        r, self.residual_max = self.residual_max, 0.0
        return r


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
