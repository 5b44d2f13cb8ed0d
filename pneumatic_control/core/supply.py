"""The measured supply pressure in the design model (issue 8 point 3; pure, no rclpy).

A supply regulator is rarely at its datasheet setting, and the supply pressure sets the fill edge
of the input gain ``R3`` of Eq. (10): a 3 MPa supply under a 4 MPa design model makes the model's
``R3`` 0.56-0.85x too large, a command-proportional disturbance the ESO follows late (13x the
nominal RMSE of case 1, docs/ROBUSTNESS.md). A bench has a supply-pressure sensor, so the
``measurement`` carries ``supply_pressure`` (absolute, Pa), and the design model of ``eso_node``
and ``controller_node`` (and of the offline loop, :func:`adopted_supply`) takes it.

Rules (:class:`MeasuredSupply`, the same for the live nodes and the offline mirror):

* a value is taken when it is finite and within :data:`SUPPLY_RANGE` (0.2-10 MPa absolute);
  anything else (NaN: not measured, a bag recorded before the field existed; a broken sensor) is
  dropped and counted (:data:`MISSING`, :data:`IMPLAUSIBLE`) and the model keeps its last good
  value (at start the design model's own supply);
* the model's entry changes only when the value differs from it by more than
  :data:`SUPPLY_DEADBAND` (10 kPa, 0.25 % of 4 MPa: sensor noise does not move the model, a
  regulator change does) and then to the measured value exactly, so an offline run with a
  constant supply uses exactly the plant's (a lockstep graph run equals ``pneumatic simulate``);
* updating is one write into the design model's packed parameter vector (the array the compiled
  kernels read): nothing is rebuilt or recompiled at 200 Hz.
"""
from __future__ import annotations

import math

from pneumatic_control.core.model import DesignModel
from pneumatic_sim.params import IDX

#: Plausible supply pressures, Pa absolute (values outside are a sensor fault, not a supply).
SUPPLY_RANGE = (0.2e6, 10.0e6)
#: Least change of the measured supply (Pa) that moves the design model.
SUPPLY_DEADBAND = 10.0e3
#: Drop reasons (keys of the node's ``DropLog.counts``).
MISSING = "supply_missing"  #: NaN / inf supply (not measured)
IMPLAUSIBLE = "supply_implausible"  #: finite but outside :data:`SUPPLY_RANGE`
_PS = IDX["supply_pressure"]
#: Description of the nodes' ``measured_supply`` parameter.
MEASURED_SUPPLY_HELP = ("the design model's supply pressure is the measurement's supply_pressure "
                        "when finite and within 0.2-10 MPa absolute (else the last good value, the drop "
                        "counted); false: the model's own supply")


def supply_reason(value: float) -> str | None:
    """Why ``value`` (Pa) is not a usable supply pressure, or None if it is."""
    if not math.isfinite(value):
        return MISSING
    if not SUPPLY_RANGE[0] <= value <= SUPPLY_RANGE[1]:
        return IMPLAUSIBLE
    return None


def adopted_supply(current: float, measured: float, *, deadband: float = SUPPLY_DEADBAND) -> float:
    """The supply (Pa) a model at ``current`` uses after the sample ``measured``: the measured
    value if it is usable and more than ``deadband`` from ``current``, else ``current``."""
    if supply_reason(measured) is None and abs(measured - current) > deadband:
        return float(measured)
    return float(current)


def with_measured_supply(model: DesignModel, measured: float) -> DesignModel:
    """The design model a run with a constant measured supply ``measured`` (Pa) ends up with (the
    offline mirror of :class:`MeasuredSupply`): ``model`` itself if the value is not taken."""
    ps = adopted_supply(model.params.supply_pressure, measured)
    if ps == model.params.supply_pressure:
        return model
    return DesignModel(model.params.replace(supply_pressure=ps))


class MeasuredSupply:
    """Feeds the measured supply pressure into ``model`` (in place: its packed vector's entry).

    Args:
        model: the design model the node's observer or controller uses (its ``array`` is changed).
        enabled: False: the model keeps its own supply and :meth:`update` does nothing.
        deadband: see :data:`SUPPLY_DEADBAND`, Pa.
    """

    def __init__(self, model: DesignModel, *, enabled: bool = True, deadband: float = SUPPLY_DEADBAND) -> None:
        if not (math.isfinite(deadband) and deadband >= 0.0):
            raise ValueError(f"supply deadband must be finite and >= 0 Pa, got {deadband}")
        self.model = model
        self.enabled = bool(enabled)
        self.deadband = float(deadband)
        self.design = float(model.params.supply_pressure)  #: the design model's own supply, Pa
        self.changes = 0  #: times the model's supply was changed
        self.dropped = 0  #: samples whose supply was not usable

    @property
    def value(self) -> float:
        """The supply pressure the model uses now, Pa."""
        return float(self.model.array[_PS])

    def update(self, measured: float) -> str | None:
        """Take one sample's measured supply (Pa); the drop reason if it is not usable (the
        model is then unchanged), else None."""
        if not self.enabled:
            return None
        reason = supply_reason(measured)
        if reason is not None:
            self.dropped += 1
            return reason
        if abs(measured - self.value) > self.deadband:
            self.model.array[_PS] = measured
            self.changes += 1
        return None

    def reset(self) -> None:
        """Back to the design model's own supply."""
        self.model.array[_PS] = self.design
