"""Offline closed-loop simulator: plant + ESO + BSMC/PID at 200 Hz, compiled with numba.

One sample ``k`` (time ``t_k = k Ts``), as the ROS graph does it::

    reference r_k = z1d(t_k) ...       controller u_k from (r_k, measurement_k, estimate_k)
    plant integrates [t_k, t_k+1] holding sat(u_k)  ->  measurement_k+1 (encoder, noisy pressures)
    ESO: predict with sat(u_k), correct with measurement_k+1  ->  estimate_k+1

The per-sample functions are the same compiled kernels the ROS nodes call (``rk4_sample``,
``eso_update``, ``bsmc_law``, ``pid_law``, ``trajectories.evaluate``), so the offline run and the ROS
run of a scenario differ only by transport timing. Pressure noise comes from
:func:`pneumatic_sim.plant.noise_stream` (the same stream a :class:`Plant` with the same seed draws).

:func:`simulate` returns every signal of one run; :func:`simulate_batch` runs many parameter sets
(plant, design model, gains, observer bandwidth per row) in parallel threads and returns metrics only.

Plant and design model are separate. The *plant* is what is simulated (default: the scenario's
plant); the *design model* is what the ESO and the BSMC believe (``R1, R2, R3`` of Eq. 10). Unless
told otherwise both functions keep the design model **nominal**: built from the scenario's plant,
whatever plant is simulated, so passing a changed plant is a mismatch run (the situation of a real
cylinder). ``model=MATCHED`` (``models=MATCHED``) builds it from each simulated plant instead (a
controller that knows the plant exactly); a :class:`DesignModel` (or a sequence of them) sets it
explicitly, e.g. an identified model. One exception, by default as on the ROS graph: the design
model's *supply pressure* is the simulated plant's, which a supply sensor in the ``measurement``
gives the nodes (``measured_supply=True``; :mod:`pneumatic_control.core.supply`); pass
``measured_supply=False`` for a model that keeps its own supply.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Literal, Mapping, Sequence, Union

import numba as nb
import numpy as np

from pneumatic_sim._jit import jit, pjit

from pneumatic_control.core import adaptation as _adapt
from pneumatic_control.core import eso as eso_mod
from pneumatic_control.core.controllers import ControllerSpec, bsmc_law, pid_law, preset_eso_bandwidth
from pneumatic_control.errors import UsageError
from pneumatic_control.core.metrics import tracking_metrics
from pneumatic_control.core.model import LAW, VALVE_LAWS, DesignModel, lumped_force, r_terms
from pneumatic_control.core.scenarios import Scenario
from pneumatic_control.core.supply import with_measured_supply
from pneumatic_control.core.trajectories import evaluate
from pneumatic_control.plant.contract import PlantInterface
from pneumatic_sim import dynamics as dyn
from pneumatic_sim.params import IDX, PlantParams
from pneumatic_sim.plant import DEFAULT_SUBSTEPS, noise_stream


#: Columns of the per-sample output of :func:`closed_loop`.
COLUMNS = (
    "t", "position", "pressure_1", "pressure_2",
    "ref_position", "ref_velocity", "ref_acceleration", "ref_jerk",
    "voltage", "unsaturated_voltage",
    "est_position", "est_velocity", "est_acceleration", "est_disturbance", "est_force",
    "true_position", "true_velocity", "true_acceleration", "true_pressure_1", "true_pressure_2",
    "true_spool", "true_friction", "true_load", "true_jerk", "true_disturbance", "true_force",
    "diag_0", "diag_1", "diag_2", "diag_3", "flow_gain", "coulomb_friction",
)
COL = {name: i for i, name in enumerate(COLUMNS)}
N_COLS = len(COLUMNS)
CTRL_BSMC = 0
CTRL_PID = 1
_ENC = IDX["_encoder_resolution"]
_NOISE = IDX["pressure_noise_std"]
_UMAX = IDX["u_max"]
_Y0 = IDX["initial_position"]
_A1 = IDX["_area_1"]
_A2 = IDX["_area_2"]
_HALF = IDX["_half_stroke"]
_FC = IDX["coulomb_friction"]
#: ``model=`` / ``models=`` value: the design model is the scenario's plant (the default).
NOMINAL = "nominal"
#: ``model=`` / ``models=`` value: the design model is the simulated plant itself.
MATCHED = "matched"
ModelChoice = Union[DesignModel, Literal["nominal", "matched"]]
#: Step (s) of the central difference along the vector field that gives the true jerk.
JERK_STEP = 1.0e-5


@jit
def _true_jerk(t: float, x: np.ndarray, u: float, P: np.ndarray, work: np.ndarray) -> float:
    """d(acceleration)/dt along the trajectory: central difference along the vector field."""
    k = work[0]
    xs = work[1]
    ka = work[2]
    dyn.dynamics(t, x, u, P, k)
    for j in range(dyn.N_STATES):
        xs[j] = x[j] + JERK_STEP * k[j]
    dyn.dynamics(t + JERK_STEP, xs, u, P, ka)
    ap = ka[1]
    for j in range(dyn.N_STATES):
        xs[j] = x[j] - JERK_STEP * k[j]
    dyn.dynamics(t - JERK_STEP, xs, u, P, ka)
    return (ap - ka[1]) / (2.0 * JERK_STEP)


@jit
def closed_loop(P: np.ndarray, PM: np.ndarray, ref_kind: int, ref_p: np.ndarray, ctrl: int,
                gains: np.ndarray, L: np.ndarray, noise: np.ndarray, n: int, dt: float,
                substeps: int, out: np.ndarray, truth: bool, latency: float, adapt: np.ndarray) -> None:
    """Run ``n`` samples; row ``k`` of ``out`` (columns :data:`COLUMNS`) is sample ``k``.
    With ``truth=False`` the plant's true-state columns (16-25) are left unset (batch runs);
    column 15, the true position, is always set.

    ``latency`` (s, ``0 <= latency <= dt``) is the time from the sample instant ``t_k`` to the
    valve receiving the command ``u_k`` computed from it: over ``[t_k, t_k + latency]`` the
    plant still holds ``u_{k-1}``, then ``u_k`` until ``t_{k+1}``. ``latency = dt`` is a
    command one whole sample late (every sample). The observer is fed the time average of
    what was held over the interval (the measurement's ``applied_voltage`` over ROS).

    ``adapt`` is the flow-gain estimator's configuration (:func:`adaptation.config`; BSMC runs
    only): when enabled, ``PM`` (which the run changes: pass a copy) takes the estimate after
    each observer update, so the ESO's prediction over an interval and the controller at its end
    use the estimate of the measurements so far, as eso_node and controller_node do. Column
    ``flow_gain`` is the estimate in force at each sample (1 without adaptation); after it the
    Coulomb friction estimate (:func:`adaptation.friction_update`, on the observer's new estimate
    and the new measurement), column ``coulomb_friction`` (N; the design model's without it).
    """
    x = np.zeros(dyn.N_STATES)
    work = np.zeros((6, dyn.N_STATES))
    dx = np.zeros(dyn.N_STATES)
    y0 = P[_Y0]
    p1e, p2e = dyn.equilibrium_pressures(P, y0)
    x[0] = y0
    x[2] = p1e
    x[3] = p2e
    enc = P[_ENC]
    sn = P[_NOISE]
    umax = P[_UMAX]
    z = np.zeros(4)
    pid_state = np.zeros(4)
    ym = dyn.quantize(x[0], enc)
    p1m = x[2] + sn * noise[0, 0]
    p2m = x[3] + sn * noise[0, 1]
    z[0] = ym
    u_prev = 0.0
    astate = _adapt.initial_state(adapt)
    adapting = ctrl == CTRL_BSMC and (adapt[_adapt.C_ENABLED] != 0.0 or adapt[_adapt.C_FRIC] != 0.0)
    m1 = 0
    if latency > 0.0:
        m1 = min(substeps, max(1, int(round(substeps * latency / dt))))
    for k in range(n):
        t = k * dt
        r0, r1, r2, r3 = evaluate(ref_kind, ref_p, t)
        if ctrl == CTRL_BSMC:
            us, u, d0, d1, d2, d3 = bsmc_law(PM, gains, ym, p1m, p2m, z[1], z[2], z[3],
                                             r0, r1, r2, r3, umax)
        else:
            d0 = r0 - ym
            us, u, d1, d2, d3 = pid_law(pid_state, gains, d0, dt, umax)
        row = out[k]
        row[0] = t
        row[1] = ym
        row[2] = p1m
        row[3] = p2m
        row[4] = r0
        row[5] = r1
        row[6] = r2
        row[7] = r3
        row[8] = us
        row[9] = u
        row[10] = z[0]
        row[11] = z[1]
        row[12] = z[2]
        row[13] = z[3]
        row[14] = lumped_force(PM, p1m, p2m, z[1], z[2])
        row[15] = x[0]  # true position (also in batch runs: the end-stop check needs it)
        if truth:  # the plant's true state at t_k, with u_k in force (u_{k-1} with latency)
            u_now = us if latency <= 0.0 else u_prev
            dyn.dynamics(t, x, u_now, P, dx)
            f_load = dyn.load_force(t, P)
            f_ext = dyn.pressure_force(x[2], x[3], P) - f_load
            ff, _ = dyn.friction_and_accel(x[1], f_ext, P)
            row[16] = x[1]
            row[17] = dx[1]
            row[18] = x[2]
            row[19] = x[3]
            row[20] = x[4]
            row[21] = ff
            row[22] = f_load
            jerk = _true_jerk(t, x, u_now, P, work)
            R1t, R2t, r3pt, r3nt = r_terms(PM, x[0], x[2], x[3])
            row[23] = jerk
            row[24] = jerk - R1t * x[1] - R2t * dx[1] - (r3pt if u_now >= 0.0 else r3nt) * u_now
            row[25] = lumped_force(PM, x[2], x[3], x[1], dx[1])
        row[26] = d0
        row[27] = d1
        row[28] = d2
        row[29] = d3
        row[30] = astate[_adapt.S_THETA]
        row[31] = PM[_FC]
        # plant over [t_k, t_k+1], then the measurement at k+1 and the observer update
        if latency <= 0.0:
            u_held = us
            dyn.rk4_sample(t, x, us, dt, substeps, P, work)
        elif m1 >= substeps:  # (latency within half a sub-step of dt, or dt itself)
            u_held = u_prev
            dyn.rk4_sample(t, x, u_prev, dt, substeps, P, work)
        else:
            u_held = (latency * u_prev + (dt - latency) * us) / dt
            dyn.rk4_sample(t, x, u_prev, latency, m1, P, work)
            dyn.rk4_sample(t + latency, x, us, dt - latency, substeps - m1, P, work)
        u_prev = us
        r1m, r2m, bu = eso_mod.input_term(PM, ym, p1m, p2m, u_held)
        ya, p1a, p2a = ym, p1m, p2m
        ym = dyn.quantize(x[0], enc)
        p1m = x[2] + sn * noise[k + 1, 0]
        p2m = x[3] + sn * noise[k + 1, 1]
        if ctrl == CTRL_BSMC:
            eso_mod.eso_update(z, ym, bu, r1m, r2m, L, dt, eso_mod.PREDICTION_SUBSTEPS)
            if adapting:
                _adapt.flow_gain_update(astate, adapt, PM, ya, p1a, p2a, ym, p1m, p2m, u_held, dt)
                _adapt.friction_update(astate, adapt, PM, ym, p1m, p2m, z[1], z[2], u_held, dt)


#: Tracking-error amplitude (m) an oscillation must exceed on both sides to count
#: (:func:`oscillation_rate`): 1 mm, 8 encoder lines, 4x the BSMC's nominal RMSE of case 1.
OSCILLATION_AMPLITUDE = 1.0e-3
#: Window (s) of :func:`oscillation_rate`.
OSCILLATION_WINDOW = 1.0


@jit
def oscillation_rate(out: np.ndarray, start: int, n: int, dt: float, amplitude: float,
                     window: float) -> float:
    """How steadily the tracking error (``position - ref_position`` of ``out``) oscillates over
    samples ``start .. n-1``: the fewest full cycles per second (Hz) in any ``window`` s of it.

    A full cycle is the error swinging from above ``+amplitude`` to below ``-amplitude`` and back;
    each crossing of the band counts half a cycle in the window where it completes, motion inside
    the band counts nothing. The minimum over consecutive windows (a remainder shorter than a
    window is dropped; a span shorter than one window is one window) is high only if the
    oscillation never stops: transients after a step or a load change leave some window quiet.
    """
    w = max(1, int(round(window / dt)))
    if n - start < w:
        w = max(1, n - start)
    side = 0
    half = 0
    fewest = 1.0e300
    for k in range(start, n):
        e = out[k, 1] - out[k, 4]
        if e >= amplitude and side != 1:
            half += 1 if side == -1 else 0
            side = 1
        elif e <= -amplitude and side != -1:
            half += 1 if side == 1 else 0
            side = -1
        if (k - start + 1) % w == 0:
            fewest = min(fewest, 0.5 * half / (w * dt))
            half = 0
    return fewest if fewest < 1.0e300 else 0.0


@jit
def end_stop_margin(out: np.ndarray, n: int, half_stroke: float) -> float:
    """Smallest distance (m) of the true position (column ``true_position``) from an end stop
    at the sample instants; 0 = the piston was on a stop."""
    m = half_stroke
    for k in range(n):
        d = half_stroke - abs(out[k, 15])
        if d < m:
            m = d
    return max(m, 0.0)


@jit
def _metrics_row(out: np.ndarray, n: int, P: np.ndarray, dt: float, res: np.ndarray) -> None:
    """The :data:`BATCH_METRICS` of one run into ``res``."""
    umax = P[_UMAX]
    s2 = 0.0
    s1 = 0.0
    mx = 0.0
    sat = 0.0
    for k in range(n):
        e = out[k, 1] - out[k, 4]
        a = abs(e)
        s2 += e * e
        s1 += a
        if a > mx:
            mx = a
        if abs(out[k, 8]) >= umax * (1.0 - 1e-9):
            sat += 1.0
    mae = s1 / n
    v = 0.0
    for k in range(n):
        d = abs(out[k, 1] - out[k, 4]) - mae
        v += d * d
    res[0] = math.sqrt(s2 / n)
    res[1] = mae
    res[2] = mx
    res[3] = sat / n
    res[4] = math.sqrt(v / n)
    res[5] = oscillation_rate(out, n // 2, n, dt, OSCILLATION_AMPLITUDE, OSCILLATION_WINDOW)
    res[6] = end_stop_margin(out, n, P[_HALF])


#: Metrics of every batch row (m, 1, Hz). ``oscillation_hz``: :func:`oscillation_rate` over the
#: second half of the run (after the start-up transient) in 1 s windows; ``end_stop_margin_m``:
#: :func:`end_stop_margin`.
BATCH_METRICS = ("rmse_m", "mae_m", "max_error_m", "saturation_fraction", "paper_rmse_m",
                 "oscillation_hz", "end_stop_margin_m")


@pjit
def _batch(P: np.ndarray, PM: np.ndarray, ref_kind: int, ref_p: np.ndarray, ctrl: int,
           G: np.ndarray, L: np.ndarray, noise: np.ndarray, n: int, dt: float, substeps: int,
           res: np.ndarray, latency: float, A: np.ndarray) -> None:
    for i in nb.prange(P.shape[0]):
        out = np.empty((n, N_COLS))
        closed_loop(P[i], PM[i], ref_kind, ref_p, ctrl, G[i], L[i], noise, n, dt, substeps, out,
                    False, latency, A[i])
        _metrics_row(out, n, P[i], dt, res[i])


@dataclass
class SimResult:
    """Every signal of one offline run (arrays of length ``n``), metrics and settings."""

    scenario: str
    controller: str
    preset: str
    gains: dict
    eso_bandwidth: float
    seed: int
    data: np.ndarray
    plant: PlantParams  #: the simulated plant
    model: DesignModel  #: the design model the ESO and the controller used
    metrics: dict = field(default_factory=dict)
    #: the plant object the run drove (``simulate(plant=<PlantInterface>)``), else None
    plant_object: Any = None
    #: the BSMC ran with the online flow-gain estimate (column ``flow_gain`` moves)
    adaptation: bool = False
    #: ... and with the online Coulomb friction estimate (column ``coulomb_friction`` moves)
    friction_adaptation: bool = False
    #: ... and with the valve law chosen online (``adaptation.LAW_SELECTION_DEFAULT``)
    valve_law_selection: bool = False
    #: the design model's valve law at the end of the run (``model.VALVE_LAWS``)
    valve_law: str = "gas"
    #: the design model's supply pressure was the measured one (``simulate(measured_supply=...)``)
    measured_supply: bool = True

    @property
    def gains_label(self) -> str:
        from pneumatic_control.core.controllers import GAIN_UNITS

        return ", ".join(f"{k} = {v:.6g} {GAIN_UNITS[k]}" for k, v in self.gains.items())

    def __getitem__(self, name: str) -> np.ndarray:
        return self.data[:, COL[name]]

    @property
    def diagnostic_fields(self) -> tuple[str, ...]:
        if self.controller == "bsmc":
            return ("e1", "e2", "e3", "s")
        return ("error", "p", "i", "d")


def _check_common(scenario: Scenario, eso_bandwidth: float, substeps: int,
                  latency: float = 0.0) -> None:
    if not (math.isfinite(latency) and 0.0 <= latency <= scenario.dt):
        raise UsageError(f"latency must be within 0 .. {scenario.dt:g} s (one sample), got {latency}")
    if not (math.isfinite(eso_bandwidth) and eso_bandwidth > 0.0):
        raise UsageError(f"observer bandwidth must be finite and > 0 rad/s, got {eso_bandwidth}")
    if substeps < 1:
        raise UsageError(f"substeps must be >= 1, got {substeps}")
    if not (scenario.duration > 0.0):
        raise UsageError(f"duration must be > 0 s, got {scenario.duration}")


def design_model(choice: ModelChoice, scenario: Scenario, plant: PlantParams, *,
                 measured_supply: bool = False) -> DesignModel:
    """The design model that ``choice`` names for a run of ``scenario`` on ``plant``: nominal
    (``scenario.plant``), matched (``plant``) or the given :class:`DesignModel`; with
    ``measured_supply`` its supply pressure is ``plant``'s, as the nodes take it from the
    measurement (:func:`pneumatic_control.core.supply.with_measured_supply`: a supply outside the
    plausible range, or within the deadband of the model's, is not taken)."""
    model = _chosen_model(choice, scenario, plant)
    return with_measured_supply(model, plant.supply_pressure) if measured_supply else model


def _chosen_model(choice: ModelChoice, scenario: Scenario, plant: PlantParams) -> DesignModel:
    if isinstance(choice, DesignModel):
        return choice
    if choice == NOMINAL:
        return DesignModel.from_plant(scenario.plant)
    if choice == MATCHED:
        return DesignModel.from_plant(plant)
    got = repr(choice) if isinstance(choice, str) else type(choice).__name__
    raise UsageError(f"design model must be {NOMINAL!r}, {MATCHED!r} or a DesignModel, got {got}")


def _adapt_config(model: DesignModel, adaptation: bool | Mapping[str, float]) -> np.ndarray:
    try:
        return _adapt.config_for(model, adaptation)
    except (TypeError, ValueError) as e:
        raise UsageError(f"adaptation settings: {e}") from None


def simulate(scenario: Scenario, controller: str = "bsmc", *, preset: str | None = None,
             gains: Mapping[str, float] | None = None, eso_bandwidth: float | None = None,
             seed: int = 0, duration: float | None = None, model: ModelChoice = NOMINAL,
             substeps: int = DEFAULT_SUBSTEPS, plant: PlantParams | PlantInterface | None = None,
             latency: float = 0.0, measured_supply: bool = True,
             adaptation: bool | Mapping[str, float] = _adapt.DEFAULT) -> SimResult:
    """Run one scenario in closed loop.

    With ``plant`` a :class:`~pneumatic_sim.params.PlantParams` (or None) the run is the compiled
    loop :func:`closed_loop`; with ``plant`` any object of the plant contract
    (:class:`pneumatic_control.plant.contract.PlantInterface`: ``reset() -> Measurement``,
    ``step(u, dt) -> Measurement``) a :class:`~pneumatic_control.core.stack.ControlStack` drives
    it sample by sample in Python (:func:`run_plant`): the same metrics, the true-state columns
    from the object's ``truth`` if it has one (NaN otherwise; ``true_position`` is then the
    measured position), ``seed`` and ``substeps`` unused (the object has its own), ``latency``
    must be 0. For :class:`pneumatic_sim.plant.Plant` both give the same run to the bit.

    Args:
        scenario: the case (plant, reference, duration, sample time).
        controller: ``bsmc`` or ``pid``.
        preset: gain preset (default: the scenario's ``controller_preset``).
        gains: gain overrides (names in ``controllers.BSMC_GAIN_NAMES`` / ``PID_GAIN_NAMES``).
        eso_bandwidth: observer bandwidth, rad/s (default: the preset's, see
            ``controllers.ESO_BANDWIDTH_PRESETS``).
        seed: pressure-noise seed.
        duration: override of the scenario's duration, s.
        model: the design model of the ESO and the BSMC (Eq. 10): :data:`NOMINAL` (default: built
            from ``scenario.plant``, also when ``plant`` is changed), :data:`MATCHED` (built from
            the simulated plant) or a :class:`DesignModel`. The PID uses none.
        substeps: plant RK4 sub-steps per sample.
        plant: the simulated plant (default ``scenario.plant``), or a plant object (see above);
            the design model stays nominal unless ``model`` says otherwise (``MATCHED`` needs
            an object's ``params``).
        latency: s from a sample instant to the valve receiving the command computed from it
            (``0 <= latency <= dt``; 0 = the paper's instantaneous controller, ``dt`` = every
            command one sample late). See :func:`closed_loop`.
        measured_supply: the design model's supply pressure is the simulated plant's (default: a
            supply sensor in the measurement, as ``eso_node`` and ``controller_node`` use it with
            ``measured_supply:=true``; every other parameter of the model stays as ``model``
            says); False: the model's own. ``SimResult.model`` is the model used.
        adaptation: the BSMC's design model takes the online flow-gain estimate
            (:mod:`pneumatic_control.core.adaptation`) each sample; column ``flow_gain`` is the
            estimate (``SimResult.model`` stays the model the run started from). A mapping is
            adaptation on with these settings (keywords of :func:`adaptation.config`).
    """
    if duration is not None:
        scenario = scenario.with_duration(duration)
    preset = preset or scenario.controller_preset
    if eso_bandwidth is None:
        eso_bandwidth = preset_eso_bandwidth(preset)
    _check_common(scenario, eso_bandwidth, substeps, latency)
    spec = ControllerSpec.resolve(controller, preset, gains)
    if plant is not None and not isinstance(plant, PlantParams):
        return run_plant(scenario, plant, spec, preset=preset, eso_bandwidth=float(eso_bandwidth),
                         model=model, latency=latency, measured_supply=measured_supply,
                         adaptation=adaptation)
    plant_p = plant or scenario.plant
    model = design_model(model, scenario, plant_p, measured_supply=measured_supply)
    n = scenario.n_samples
    out = np.empty((n, N_COLS))
    L = eso_mod.discrete_gains(eso_bandwidth, scenario.dt)
    pm = model.array.copy()  # the run's own design model vector (the estimates write into it)
    closed_loop(plant_p.to_array(), pm, scenario.reference.kind_id, scenario.reference.array,
                CTRL_BSMC if controller == "bsmc" else CTRL_PID, spec.array(), L,
                noise_stream(seed, n + 1), n, scenario.dt, int(substeps), out, True, float(latency),
                _adapt_config(model, adaptation))
    res = SimResult(scenario.name, controller, preset, spec.gains, float(eso_bandwidth), int(seed), out,
                    plant_p, model, measured_supply=bool(measured_supply))
    return _with_metrics(res, scenario.dt, adaptation, VALVE_LAWS[int(pm[LAW])])


def _with_metrics(res: SimResult, dt: float, adaptation: bool | Mapping[str, float],
                  valve_law: str) -> SimResult:
    """``res`` with the metrics of :func:`simulate` (u_max and half stroke of ``res.plant``) and
    the design model's valve law at the end."""
    out, n = res.data, len(res.data)
    res.metrics = tracking_metrics(out[:, COL["t"]], out[:, COL["position"]], out[:, COL["ref_position"]],
                                   out[:, COL["voltage"]], u_max=res.plant.u_max)
    res.metrics["oscillation_hz"] = oscillation_rate(out, n // 2, n, dt, OSCILLATION_AMPLITUDE,
                                                     OSCILLATION_WINDOW)
    res.metrics["end_stop_margin_m"] = end_stop_margin(out, n, res.plant.half_stroke)
    res.adaptation = bool(adaptation) and res.controller == "bsmc"
    res.friction_adaptation = res.adaptation and _adapt.friction_on(adaptation)
    res.valve_law_selection = res.adaptation and _adapt.law_selection_on(adaptation)
    res.valve_law = valve_law
    if res.adaptation:
        res.metrics["flow_gain_final"] = float(out[-1, COL["flow_gain"]])
        res.metrics["coulomb_friction_final_n"] = float(out[-1, COL["coulomb_friction"]])
    return res


def _object_model(choice: ModelChoice, scenario: Scenario, plant: Any) -> DesignModel:
    params = getattr(plant, "params", None)
    if choice == MATCHED and not isinstance(params, PlantParams):
        raise UsageError(f"model {MATCHED!r} needs the plant object's params (a PlantParams); "
                         f"{type(plant).__name__} has none: pass a DesignModel")
    return _chosen_model(choice, scenario, params if isinstance(params, PlantParams) else scenario.plant)


def run_plant(scenario: Scenario, plant: PlantInterface, spec: ControllerSpec, *, preset: str,
              eso_bandwidth: float, model: ModelChoice = NOMINAL, latency: float = 0.0,
              measured_supply: bool = True, adaptation: bool | Mapping[str, float] = _adapt.DEFAULT) -> SimResult:
    """:func:`simulate` against a plant object: ``plant.reset()``, then per sample
    :meth:`ControlStack.step <pneumatic_control.core.stack.ControlStack.step>` and
    ``plant.step(command.voltage, dt)`` (Python, one sample at a time). The measured supply is
    taken from the measurements by the stack (NaN: the model keeps its own). On any error the
    plant's ``safe()`` is called (if it has one) before the error goes on."""
    from pneumatic_control.core.stack import ControlStack
    from pneumatic_control.plant.contract import make_safe

    if not (callable(getattr(plant, "reset", None)) and callable(getattr(plant, "step", None))):
        raise UsageError(f"plant must be PlantParams or an object with reset() and step(u, dt); "
                         f"got {type(plant).__name__}")
    if latency != 0.0:
        raise UsageError(f"a plant object runs without simulated latency (0 s), got {latency} s")
    dm = _object_model(model, scenario, plant)
    stack = ControlStack(dm, spec.name, dt=scenario.dt, preset=preset, gains=spec.gains,
                         eso_bandwidth=eso_bandwidth, measured_supply=measured_supply,
                         adaptation=adaptation)
    n, dt = scenario.n_samples, scenario.dt
    out = np.full((n, N_COLS), np.nan)
    try:
        meas = plant.reset()
        first = meas
        for k in range(n):
            t = k * dt
            ref = scenario.reference.sample(t)
            _truth_row(out[k], plant, meas)
            cmd = stack.step(ref, meas, dt)
            est, diag = stack.estimate, stack.output.diagnostics
            out[k, :10] = (t, meas.position, meas.pressure_1, meas.pressure_2, *ref, *cmd)
            if est is not None:
                out[k, 10:15] = est
            out[k, 26:30] = diag[:4]
            out[k, 30] = stack.flow_gain
            out[k, 31] = stack.coulomb_friction
            meas = plant.step(cmd.voltage, dt)
    except BaseException:
        make_safe(plant)
        raise
    used = with_measured_supply(dm, first.supply_pressure) if measured_supply else dm
    params = getattr(plant, "params", None)
    res = SimResult(scenario.name, spec.name, preset, spec.gains, float(eso_bandwidth),
                    int(getattr(plant, "seed", -1)), out,
                    params if isinstance(params, PlantParams) else used.params, used, plant_object=plant,
                    measured_supply=bool(measured_supply))
    return _with_metrics(res, dt, adaptation, stack.valve_law)


def _truth_row(row: np.ndarray, plant: Any, meas: Any) -> None:
    """The true-state columns 15-22 from ``plant.truth`` (a :class:`~pneumatic_msgs_py.samples.Truth`)
    if the plant has one; else only ``true_position``, the measured position."""
    truth = getattr(plant, "truth", None)
    if truth is None:
        row[15] = meas.position
        return
    row[15:23] = truth


def simulate_batch(scenario: Scenario, controller: str, *, plants: Sequence[PlantParams] | None = None,
                   gains: Sequence[Mapping[str, float]] | None = None,
                   eso_bandwidths: Sequence[float] | None = None,
                   models: Sequence[DesignModel] | Literal["nominal", "matched"] = NOMINAL,
                   preset: str | None = None, seed: int = 0, substeps: int = DEFAULT_SUBSTEPS,
                   latency: float = 0.0, measured_supply: bool = True,
                   adaptation: bool | Mapping[str, float] = _adapt.DEFAULT, cluster: str | None = None,
                   chunk_size: int | None = None) -> dict[str, np.ndarray]:
    """Run many parameter sets of one scenario in parallel (numba threads), metrics only.

    Each of ``plants``, ``gains`` (overrides on ``preset``) and ``eso_bandwidths`` is either None
    (the scenario's default for every row) or a sequence of the common length ``N``. ``models``
    is the design model of every row: :data:`NOMINAL` (default: ``scenario.plant`` for every row,
    whatever the row's plant, so changed ``plants`` are mismatch runs), :data:`MATCHED` (each
    row's own plant) or a sequence of ``N`` :class:`DesignModel`. All rows share the noise of
    ``seed`` and the command ``latency`` (s, see :func:`simulate`). ``measured_supply`` (default)
    gives each row's design model the supply pressure of the row's plant (see :func:`simulate`);
    ``adaptation`` gives every BSMC row the online flow-gain estimate (see :func:`simulate`).

    ``plants`` may also be plant objects (:class:`~pneumatic_control.plant.contract.PlantInterface`):
    each row is then :func:`simulate` against its object, one after the other in Python (see
    :func:`run_plant`; ``eso_bandwidths`` and ``models`` as above, ``seed`` and ``substeps`` unused).

    ``cluster`` runs the rows in chunks of ``chunk_size`` (default
    :data:`~pneumatic_control.cluster.DEFAULT_CHUNK_SIZE`) on a Dask cluster: ``"local:N"`` (``N``
    worker processes here) or a scheduler address (``tcp://HOST:PORT``); the result is the same
    to the bit (:mod:`pneumatic_control.cluster`). For several calls on one cluster, or a
    checkpoint, use a :class:`~pneumatic_control.cluster.Runner`.

    Returns:
        ``{metric name: array (N,)}`` for :data:`BATCH_METRICS`.
    """
    if plants is not None and any(not isinstance(p, PlantParams) for p in plants):
        if cluster is not None:
            raise UsageError("cluster: the rows run on a cluster are PlantParams; plant objects run "
                             "here, one after the other (pass cluster=None)")
        return _batch_objects(scenario, controller, list(plants), gains=gains, eso_bandwidths=eso_bandwidths,
                              models=models, preset=preset, latency=latency,
                              measured_supply=measured_supply, adaptation=adaptation)
    if cluster is not None or chunk_size is not None:
        from pneumatic_control.cluster import DEFAULT_CHUNK_SIZE, Runner

        with Runner(cluster, chunk_size=DEFAULT_CHUNK_SIZE if chunk_size is None else chunk_size) as r:
            return r.simulate_batch(scenario, controller, plants=plants, gains=gains,
                                    eso_bandwidths=eso_bandwidths, models=models, preset=preset, seed=seed,
                                    substeps=substeps, latency=latency, measured_supply=measured_supply,
                                    adaptation=adaptation)
    explicit = None if isinstance(models, str) else list(models)
    lengths = {len(s) for s in (plants, gains, eso_bandwidths, explicit) if s is not None}
    if len(lengths) > 1:
        raise UsageError(f"batch sequences differ in length: {sorted(lengths)}")
    count = lengths.pop() if lengths else 1
    plants = list(plants) if plants is not None else [scenario.plant] * count
    if explicit is None:
        explicit = [_chosen_model(models, scenario, p) for p in plants]
    gsets = list(gains) if gains is not None else [{}] * count
    preset = preset or scenario.controller_preset
    default_bw = preset_eso_bandwidth(preset)
    bws = list(eso_bandwidths) if eso_bandwidths is not None else [default_bw] * count
    for bw in bws:
        _check_common(scenario, bw, substeps, latency)
    P = np.stack([p.to_array() for p in plants])
    dms = [design_model(m, scenario, p, measured_supply=measured_supply) for m, p in zip(explicit, plants)]
    PM = np.stack([m.array for m in dms])
    A = np.stack([_adapt_config(m, adaptation) for m in dms])
    G = np.stack([ControllerSpec.resolve(controller, preset, g).array() for g in gsets])
    L = np.stack([eso_mod.discrete_gains(bw, scenario.dt) for bw in bws])
    n = scenario.n_samples
    res = np.empty((count, len(BATCH_METRICS)))
    _batch(P, PM, scenario.reference.kind_id, scenario.reference.array,
           CTRL_BSMC if controller == "bsmc" else CTRL_PID, G, L, noise_stream(seed, n + 1), n,
           scenario.dt, int(substeps), res, float(latency), A)
    return {name: res[:, i].copy() for i, name in enumerate(BATCH_METRICS)}


def _batch_objects(scenario: Scenario, controller: str, plants: list, *, gains, eso_bandwidths, models,
                   preset, latency, measured_supply, adaptation) -> dict[str, np.ndarray]:
    """:func:`simulate_batch` rows on plant objects: :func:`simulate` per row, the batch metrics."""
    count = len(plants)
    rows = {"gains": gains, "eso_bandwidths": eso_bandwidths,
            "models": None if isinstance(models, str) else models}
    for name, seq in rows.items():
        if seq is not None and len(seq) != count:
            raise UsageError(f"batch sequences differ in length: plants {count}, {name} {len(seq)}")
    res = np.empty((count, len(BATCH_METRICS)))
    for i, plant in enumerate(plants):
        r = simulate(scenario, controller, preset=preset, plant=plant, latency=latency,
                     gains=None if gains is None else gains[i],
                     eso_bandwidth=None if eso_bandwidths is None else eso_bandwidths[i],
                     model=models if isinstance(models, str) else models[i],
                     measured_supply=measured_supply, adaptation=adaptation)
        _metrics_row(r.data, len(r.data), r.plant.to_array(), scenario.dt, res[i])
    return {name: res[:, i].copy() for i, name in enumerate(BATCH_METRICS)}
