"""One control stack: observer, measured supply, flow-gain estimate, divergence guard and
controller, with the rules the ROS graph runs (pure, no rclpy).

A loop of one's own (a bench driver, a test, :func:`~pneumatic_control.core.simulate.simulate`
with a plant object) and the graph get the same behaviour from :class:`ControlStack`::

    stack = ControlStack.from_scenario(get_scenario("1"))       # BSMC, preset 200hz, w_o 40 rad/s
    meas = plant.reset()
    for k in range(n):
        cmd = stack.step(reference.sample(k * dt), meas, dt)    # Command(voltage, unsaturated)
        meas = plant.step(cmd.voltage, dt)

One sample ``k`` (:meth:`ControlStack.step`), the order of ``eso_node`` then ``controller_node``:

1. :class:`ObserverHalf` (``eso_node``): the measured supply pressure goes into the observer's
   model (:class:`~pneumatic_control.core.supply.MeasuredSupply`: NaN = not measured, dropped and
   counted, the model keeps its last good value); the ESO starts from the measurement (first
   sample, after :meth:`ControlStack.resume`) or updates over ``dt`` with the voltage the
   measurement says was held (Eq. 12); the flow-gain estimate takes the interval that ended at
   the measurement (:class:`~pneumatic_control.core.adaptation.FlowGainEstimator`, if on); the
   divergence guard (:class:`~pneumatic_control.core.eso.DivergenceGuard`) resets the observer
   from the measurement when its position estimate has left it.
2. :class:`ControllerHalf` (``controller_node``): the same supply rule and the same flow-gain rule
   on the same measurements into the controller's *own* model, then the BSMC (Eq. 25, with the
   estimate) or the PID.

Each half owns a :meth:`~pneumatic_control.core.model.DesignModel.copy` of the design model:
the supply and flow-gain writes of one never reach the other or the caller's model, and the two
halves hold equal models because they apply equal rules to equal measurements (what the two
processes of the four-process graph do). ``simulate()``'s compiled loop is the same composition
on the same kernels (one shared packed vector, which is equal to both copies here): a
``ControlStack`` driven sample by sample against :class:`pneumatic_sim.plant.Plant` reproduces it
to the bit (test_stack.py).
"""
from __future__ import annotations

import math
from typing import Mapping

from pneumatic_control.core.adaptation import DEFAULT as ADAPTATION_DEFAULT, FlowGainEstimator
from pneumatic_control.core.adaptation import settings as adaptation_settings
from pneumatic_control.core.controllers import (
    CONTROLLER_NAMES, ControlOutput, make_controller, preset_eso_bandwidth)
from pneumatic_control.core.eso import DIVERGENCE_SAMPLES, DIVERGENCE_THRESHOLD, ESO, DivergenceGuard
from pneumatic_control.core.model import DesignModel
from pneumatic_control.core.supply import MeasuredSupply
from pneumatic_control.errors import UsageError
from pneumatic_msgs_py.samples import Command, Estimate, Measurement, Reference
from pneumatic_sim.params import PlantParams

#: ``adaptation=`` value: off, on with the defaults, or on with these settings
#: (keywords of :func:`pneumatic_control.core.adaptation.config`).
Adaptation = bool | Mapping[str, float]


def _estimator(model: DesignModel, adaptation: Adaptation, dt: float) -> FlowGainEstimator | None:
    """The flow-gain estimator of ``model`` (None when off), its kernels compiled now."""
    settings = adaptation_settings(adaptation)
    if settings is None:
        return None
    est = FlowGainEstimator(model, **settings)
    est.update(0.0, 3e5, 3e5, 0.0, dt), est.update(0.0, 3e5, 3e5, 0.0, dt)  # compile, not at sample 1
    est.update_friction(0.0, 3e5, 3e5, 0.0, 0.0, 0.0, dt)
    est.reset()
    return est


def _check_dt(dt: float) -> float:
    dt = float(dt)
    if not (math.isfinite(dt) and dt > 0.0):
        raise ValueError(f"dt must be finite and > 0 s, got {dt}")
    return dt


def _check_measurement(meas: Measurement) -> None:
    if not all(math.isfinite(v) for v in tuple(meas)[:4]):  # (the supply may be NaN: not measured)
        raise ValueError(f"measurement must be finite, got {meas}")


class ObserverHalf:
    """The observer side of the stack (what ``eso_node`` runs), on its own design model.

    Args:
        eso: the observer (its ``dt`` is the nominal sample period).
        divergence: the divergence guard (None: no guard).
        supply: feeds the measured supply into the observer's model (None: off).
        adaptation: the flow-gain estimate of the observer's model (None: off).

    :meth:`build` makes all four on a copy of a design model; the constructor takes them as
    they are (they must share the model the ESO reads).
    """

    def __init__(self, eso: ESO, *, divergence: DivergenceGuard | None = None,
                 supply: MeasuredSupply | None = None,
                 adaptation: FlowGainEstimator | None = None) -> None:
        self.eso = eso
        self.divergence = divergence
        self.supply = supply
        self.supply_reason: str | None = None  #: why the newest sample's supply was dropped, or None
        self.adaptation = adaptation
        self.updates = 0  #: samples updated over one period
        self.resets = 0  #: starts from a measurement (first sample, gaps, restarts)
        self.divergence_resets = 0  #: resets asked for by the divergence guard
        self.residual = math.nan  #: newest y - z1_hat, m
        self.residual_max = 0.0  #: largest |y - z1_hat| since :meth:`take_residual_max`, m
        self.estimate: Estimate | None = None  #: newest estimate

    @classmethod
    def build(cls, model: DesignModel, *, dt: float, bandwidth: float | None = None,
              measured_supply: bool = True, adaptation: Adaptation = ADAPTATION_DEFAULT,
              divergence: bool = True, divergence_threshold: float = DIVERGENCE_THRESHOLD,
              divergence_samples: int = DIVERGENCE_SAMPLES) -> "ObserverHalf":
        """The observer half on a copy of ``model``: bandwidth (rad/s, default the default
        preset's), measured supply, flow-gain estimate (on by default, as in the nodes) and
        divergence guard (threshold m, samples) as ``eso_node``'s parameters of the same names.
        The kernels are compiled here, not on the first sample."""
        own = model.copy()
        bw = preset_eso_bandwidth() if bandwidth is None else float(bandwidth)
        eso = ESO(own, bandwidth=bw, dt=_check_dt(dt))
        warm = Measurement(0.0, 3e5, 3e5, 0.0)
        eso.reset(warm), eso.update(warm, eso.dt), eso.reset()
        guard = (DivergenceGuard(threshold=divergence_threshold, samples=divergence_samples)
                 if divergence else None)
        return cls(eso, divergence=guard, supply=MeasuredSupply(own, enabled=measured_supply),
                   adaptation=_estimator(own, adaptation, eso.dt))

    @property
    def model(self) -> DesignModel:
        """The observer's own design model."""
        return self.eso.model

    def observe(self, meas: Measurement, *, restart: bool = False) -> tuple[Estimate, bool]:
        """The estimate for ``meas`` and whether the divergence guard reset the observer on it.

        ``restart``: start again from the measurement (a gap or a restart of the sample
        stream; the first sample always does); else one update over the nominal period.
        :attr:`supply_reason` says why the measured supply was not taken.

        Raises:
            ValueError: a non-finite position, pressure or voltage (nothing changes).
        """
        _check_measurement(meas)
        self.supply_reason = None if self.supply is None else self.supply.update(meas.supply_pressure)
        if restart or not self.eso.started:
            est = self._reset(meas)
            if self.adaptation is not None:
                self.adaptation.restart()
        else:
            est = self.eso.update(meas, self.eso.dt)
            self.updates += 1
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
        if self.adaptation is not None:  # (the estimate published, as the controller half gets it)
            self.adaptation.update_friction(meas.position, meas.pressure_1, meas.pressure_2,
                                            est.velocity, est.acceleration, meas.applied_voltage,
                                            self.eso.dt)
        self.residual = residual
        if not math.isfinite(residual) or abs(residual) > self.residual_max:
            self.residual_max = abs(residual)
        self.estimate = est
        return est, diverged

    def _reset(self, meas: Measurement) -> Estimate:
        self.resets += 1
        if self.divergence is not None:
            self.divergence.reset()
        return self.eso.reset(meas)

    def reset(self) -> None:
        """Back to the start: no measurement yet, the model's own supply and flow gain."""
        self.eso.reset()
        if self.divergence is not None:
            self.divergence.reset()
        if self.supply is not None:
            self.supply.reset()
        if self.adaptation is not None:
            self.adaptation.reset()
        self.estimate = None
        self.residual, self.residual_max = math.nan, 0.0

    def take_residual_max(self) -> float:
        """The largest ``|y - z1_hat|`` since the previous call, m (then starts again)."""
        r, self.residual_max = self.residual_max, 0.0
        return r


class ControllerHalf:
    """The controller side of the stack (what ``controller_node`` runs), on its own design model.

    Args:
        name: ``bsmc`` or ``pid``.
        model: the design model (copied: the half owns its copy).
        gains: the resolved gains (``controllers.resolve_gains``).
        dt: nominal sample period, s (the flow-gain estimate's interval).
        measured_supply: the measured supply goes into the model (BSMC only: the PID has none).
        adaptation: the flow-gain estimate of the model (BSMC only).
    """

    def __init__(self, name: str, model: DesignModel, gains: Mapping[str, float], *, dt: float,
                 measured_supply: bool = True, adaptation: Adaptation = ADAPTATION_DEFAULT) -> None:
        if name not in CONTROLLER_NAMES:
            raise UsageError(f"unknown controller {name!r}; choose one of {list(CONTROLLER_NAMES)}")
        self.name = name
        self.dt = _check_dt(dt)
        self.model = model.copy()
        bsmc = name == "bsmc"
        self.supply = MeasuredSupply(self.model, enabled=measured_supply and bsmc)
        self.supply_reason: str | None = None  #: why the newest sample's supply was dropped, or None
        self.adaptation = _estimator(self.model, adaptation, self.dt) if bsmc else None
        self.ctl = make_controller(name, model=self.model, gains=gains)
        self.ctl.step(Reference(0.0, 0.0, 0.0, 0.0), Measurement(0.0, 3e5, 3e5, 0.0),
                      Estimate(0.0, 0.0, 0.0, 0.0, 0.0), self.dt)  # compile now
        self.ctl.reset()
        self._fresh = True
        self.output: ControlOutput | None = None  #: newest output (with the diagnostics)

    @property
    def needs_estimate(self) -> bool:
        return self.ctl.needs_estimate

    def control(self, ref: Reference, meas: Measurement, est: Estimate | None, dt: float, *,
                new_interval: bool = False, friction_feedforward: bool = True) -> ControlOutput:
        """The command for ``meas``: supply and flow-gain rules into the own model, then the law.

        ``dt`` is the controller's sample time (s; the PID integrates over it). ``new_interval``:
        the flow-gain estimate starts a new interval at this measurement (after an outage or a
        stamp step other than one period, as ``eso_node``'s gate; the first sample always does).
        ``friction_feedforward=False``: the BSMC's friction feedforward off for this sample
        (:meth:`pneumatic_control.core.controllers.BSMC.step`; the PID has none).

        Raises:
            ValueError: non-finite input, ``dt <= 0``, or a BSMC without an estimate (the model
                may then have taken this sample's supply and flow gain; the command is not given).
        """
        self.supply_reason = None
        _check_dt(dt)
        _check_measurement(meas)
        self.supply_reason = self.supply.update(meas.supply_pressure)
        if self.adaptation is not None:
            if new_interval or self._fresh:
                self.adaptation.restart()
            self.adaptation.update(meas.position, meas.pressure_1, meas.pressure_2,
                                   meas.applied_voltage, self.dt)
            if est is not None:
                self.adaptation.update_friction(meas.position, meas.pressure_1, meas.pressure_2,
                                                est.velocity, est.acceleration,
                                                meas.applied_voltage, self.dt)
        self._fresh = False
        if self.name == "bsmc":
            self.output = self.ctl.step(ref, meas, est, dt, friction_feedforward=friction_feedforward)
        else:
            self.output = self.ctl.step(ref, meas, est, dt)
        return self.output

    def resume(self) -> None:
        """After an outage: the controller's own resume (PID: integrator kept, derivative
        restarted); the flow-gain estimate starts a new interval at the next sample."""
        self.ctl.resume()
        self._fresh = True

    def reset(self) -> None:
        """Back to the start: controller state, the model's own supply and flow gain."""
        self.ctl.reset()
        self.supply.reset()
        if self.adaptation is not None:
            self.adaptation.reset()
        self._fresh = True
        self.output = None


class ControlStack:
    """Observer + measured supply + flow-gain estimate + divergence guard + controller.

    Args:
        model: the design model (copied into each half; the caller's is never written).
        controller: ``bsmc`` or ``pid`` (the PID runs no observer: it uses none).
        preset: gain preset (default ``controllers.DEFAULT_PRESET``).
        gains: gain overrides on the preset.
        eso_bandwidth: observer bandwidth, rad/s (default: the preset's, as ``simulate`` and
            ``eso_node``).
        dt: nominal sample period, s.
        measured_supply: ``Measurement.supply_pressure`` goes into the models (default).
        adaptation: the flow-gain estimate (on by default, as in the nodes; a mapping: on, with
            these settings).
        divergence: the observer's divergence guard (default on, as ``eso_node``).
    """

    def __init__(self, model: DesignModel, controller: str = "bsmc", *, dt: float,
                 preset: str | None = None, gains: Mapping[str, float] | None = None,
                 eso_bandwidth: float | None = None, measured_supply: bool = True,
                 adaptation: Adaptation = ADAPTATION_DEFAULT, divergence: bool = True,
                 divergence_threshold: float = DIVERGENCE_THRESHOLD,
                 divergence_samples: int = DIVERGENCE_SAMPLES) -> None:
        from pneumatic_control.core.controllers import resolve_gains

        self.dt = _check_dt(dt)
        self.preset = preset
        self.gains = resolve_gains(controller, preset, gains)
        self.controller = ControllerHalf(controller, model, self.gains, dt=self.dt,
                                         measured_supply=measured_supply, adaptation=adaptation)
        self.eso_bandwidth = preset_eso_bandwidth(preset) if eso_bandwidth is None else float(eso_bandwidth)
        self.observer = (ObserverHalf.build(model, dt=self.dt, bandwidth=self.eso_bandwidth,
                                            measured_supply=measured_supply, adaptation=adaptation,
                                            divergence=divergence, divergence_threshold=divergence_threshold,
                                            divergence_samples=divergence_samples)
                         if self.controller.needs_estimate else None)
        self._restart = True

    @classmethod
    def from_scenario(cls, scenario, controller: str | None = None, *, preset: str | None = None,
                      model: DesignModel | PlantParams | None = None, **options) -> "ControlStack":
        """The stack the graph runs for ``scenario``: its controller (default the scenario's),
        its preset (default the scenario's ``controller_preset``), the preset's observer
        bandwidth, the scenario's sample time and plant as the design model (or ``model``);
        ``options`` as the constructor's."""
        if isinstance(model, PlantParams):
            model = DesignModel(model)
        return cls(model or DesignModel(scenario.plant), controller or scenario.controller,
                   dt=scenario.dt, preset=preset or scenario.controller_preset, **options)

    @property
    def name(self) -> str:
        return self.controller.name

    @property
    def estimate(self) -> Estimate | None:
        """The newest observer estimate (None for the PID or before the first sample)."""
        return None if self.observer is None else self.observer.estimate

    @property
    def output(self) -> ControlOutput | None:
        """The newest controller output (voltage, unsaturated voltage, diagnostics)."""
        return self.controller.output

    @property
    def flow_gain(self) -> float:
        """The flow-gain factor the controller's model uses now (1 without adaptation)."""
        a = self.controller.adaptation
        return 1.0 if a is None else a.value

    @property
    def coulomb_friction(self) -> float:
        """The Coulomb friction the controller's model uses now, N (the design model's without
        the friction estimate)."""
        return self.controller.model.coulomb_friction

    @property
    def valve_law(self) -> str:
        """The valve law the controller's model uses now (``model.VALVE_LAWS``; the design
        model's own unless the flow-gain estimate's law selection switched it)."""
        return self.controller.model.valve_law

    def step(self, ref: Reference, meas: Measurement, dt: float) -> Command:
        """The valve command for measurement ``meas`` (``applied_voltage``: the voltage held over
        the ``dt`` s that ended at it) and reference ``ref`` at its instant.

        ``dt`` must be within 1 % of the stack's period (the observer's gains are for it): after
        an outage call :meth:`resume` first.

        Raises:
            ValueError: non-finite reference or measurement, ``dt <= 0`` or off the period. The
                stack is then unchanged for a bad reference or measurement.
        """
        dt = _check_dt(dt)
        if abs(dt - self.dt) > 0.01 * self.dt:
            raise ValueError(f"dt {dt} s differs from the stack's sample time {self.dt} s")
        if not all(math.isfinite(v) for v in ref):
            raise ValueError(f"reference must be finite, got {tuple(ref)}")
        _check_measurement(meas)
        restart, self._restart = self._restart, False
        est = None
        if self.observer is not None:
            est, _ = self.observer.observe(meas, restart=restart)
        out = self.controller.control(ref, meas, est, self.dt, new_interval=restart)
        return Command(out.voltage, out.unsaturated_voltage)

    def resume(self) -> None:
        """After an outage (samples missed): the observer starts again from the next measurement,
        the controller resumes (PID integrator kept), the flow-gain estimate keeps its value and
        starts a new interval."""
        self._restart = True
        self.controller.resume()

    def reset(self) -> None:
        """Back to the state after construction (design supply and flow gain, no history)."""
        self._restart = True
        self.controller.reset()
        if self.observer is not None:
            self.observer.reset()
