"""Online estimation of the valve's flow gain (pure, no rclpy).

The valve's flow gain is what a bench knows least, and it is the input gain ``R3`` of Eq. (10):
a sonic conductance x0.7 makes the BSMC's input gain 1/0.7 too large, a command-proportional
disturbance the ESO follows late (docs/ROBUSTNESS.md). :class:`FlowGainEstimator` estimates the
factor ``theta`` on the design model's valve conductance (``gas`` law: the sonic conductance;
``paper`` law: the gain ``g``), so every mass-flow term of the model, and so ``R3``, scales by
``theta``, and writes it into the design model each sample (:meth:`DesignModel.set_flow_gain`).

The regression (one scalar ``theta``), over the sample interval ``[t_a, t_b]``
(the previous and the new measurement). The chamber law of both the plant
(``pneumatic_sim.dynamics``) and the design model (``core.model``), ``gas`` law, is::

    dp1/dt = n/V1 (R T qm1 - p1 A1 v)   <=>   V1/(n p1) dp1/dt + A1 dy/dt = R T qm1 / p1
    dp2/dt = n/V2 (R T qm2 + p2 A2 v)   <=>   V2/(n p2) dp2/dt - A2 dy/dt = R T qm2 / p2

(``paper`` law: ``beta = kappa p`` or the constant ``beta_e`` for ``n p``, the volume flow
``g R11 xv`` for ``R T qm / p``). Integrated over the interval with the volume at its mean
position, the left side is measured without any derivative::

    z1 = V1_mean / n * ln(p1_b / p1_a) + A1 (y_b - y_a)      (beta_e: V1 (p1_b - p1_a) / beta_e)
    z2 = V2_mean / n * ln(p2_b / p2_a) - A2 (y_b - y_a)

and the right side is ``theta * phi_i``: the model's volume flow per unit conductance factor
(ISO 6358 at the interval's mean pressures, the measured supply, the model's conductance)
times the spool's mean opening over the interval. The two chamber rows are combined into one,
weighted by each chamber's stiffness ``b_i A_i / V_i`` (:data:`ROWS`): the combination that is
the input term ``R3 u`` of Eq. (10). The spool's opening comes from the held
voltage through the model's spool (second order, ``valve_natural_frequency``,
``valve_damping``; the plant's 80 Hz spool lags the command by about 3 ms of the 5 ms sample),
integrated by RK4 with :data:`SPOOL_SUBSTEPS` sub-steps. Rows are scaled by the full-open flow
so both are dimensionless. Position enters as the measured difference (the exact mean velocity
over the interval, to the encoder's resolution), not the observer's velocity, which lags by its
bandwidth.

Estimator: scalar recursive least squares with exponential forgetting (:data:`FORGETTING`),
covariance bounded (:data:`COVARIANCE_MAX`, no wind-up while the data are poor), each step's
change bounded (:data:`RATE_MAX` per second) and the estimate projected onto
:data:`THETA_BOUNDS`. A sample updates nothing (the estimate and covariance frozen) when the data
say nothing about the valve's flow (:data:`REASONS`): the held voltage exactly 0 V (a watchdog
trip, an e-stop, a valve hold), the spool near its closed centre (the leakage, not in the model,
dominates) or crossing it within the interval, the command saturated, the piston within
:data:`END_STOP_MARGIN` of an end stop (the impact is not in the model), pressures implausible
(non-finite, below half the exhaust or above :data:`PRESSURE_MAX` times the model's supply). A chamber row whose model flow is
under :data:`ROW_MIN` of the full-open flow (a chamber at its supply or exhaust pressure) is
left out.

Friction (:func:`friction_update`). The BSMC's friction feedforward pushes with the design
model's Coulomb friction ``F_c`` at each reversal of the reference (``controllers``); seals that
rub twice as hard leave the rest of each impulse to the observer (case 1, friction x2: 2.6x the
nominal RMSE). The force balance of Eq. (1) with the observer's velocity and acceleration and the
measured pressures gives the lumped force (``model.lumped_force``, the estimate's
``disturbance_force``)::

    F_L = p1 A1 - p2 A2 - m a_hat - b v_hat  ~  F_c sign(v) + F_0     (F_0: load, anything constant)

The estimate keeps one forgetting mean of ``F_L`` per direction of motion (:data:`FRICTION_FORGETTING`),
each updated only while the piston moves that way, so ``F_c = (mean_out - mean_in) / 2`` (``F_0``
cancels); a single least-squares fit of ``F_c sign(v) + F_0`` cannot tell
the two apart during a long stroke one way (case 2's 10 s ramps), and its forgetting lets them
drift. Until each direction has :data:`FRICTION_SAMPLES_MIN` samples the model's value stays. A
sample is used only when the force balance describes sliding friction: a voltage applied (not a
watchdog trip, e-stop or hold), plausible pressures, the piston away from the end stops, the
observer's speed at least :data:`FRICTION_VELOCITY_MIN` (above the Stribeck region of the bench
model, 0.02 m/s) and the encoder's displacement over the last :data:`FRICTION_WINDOW` samples in
the same direction and at least that speed (a sticking piston's force is anywhere within its
static friction while the observer's velocity lags), and the observer's acceleration at most
:data:`FRICTION_ACCELERATION_MAX` (its lag and any mass error enter as ``m (a - a_hat)``). The
estimate is projected onto :data:`FRICTION_BOUNDS` times the model's value, moves at most
:data:`FRICTION_RATE_MAX` times it per second, and is written into the model's
``coulomb_friction`` (:meth:`DesignModel.set_coulomb_friction`), the magnitude the feedforward uses;
nothing else of the model reads it. A viscous friction unlike the model's biases it (the means
then differ by ``2 (b_true - b) mean|v|``).

The valve's law (:func:`_select_law`). A factor scales a law; it cannot turn one pressure
dependence into another. The design model's ``gas`` law (ISO 6358: choked flow, nearly
independent of the downstream pressure) and the ``paper`` law (an orifice, ``g sqrt(dp)``,
Eqs. 4-9) are the two shapes a proportional valve's flow is usually written in, and a valve
between or unlike them leaves a state-dependent error no factor removes (case 1 on a ``paper``
valve: 6.3x the nominal RMSE with the factor estimated, 1.4x with the model on the right law). So
a second scalar least squares, with the same forgetting, bounds and rate, fits a factor on the
other law from the same measured left sides, sample by sample. To compare the two, the rows
and left sides are summed over blocks of :data:`LAW_BLOCK` samples that both laws fit (a
sample the estimator skips, a gate or no flow, leaves the block open; one that only the law in
use fits ends it). Over a run of consecutive samples the logarithms of the pressures telescope,
so the sensor noise of a block is about that of two samples while its flow is ten samples'
worth: case 1 on a gas / a ``paper`` plant, with blocks of strictly consecutive samples, the
right law's least-squares error relative to the flow was 0.019 / 0.037 per sample and 0.0006 /
0.0003 per block, the wrong law's 0.035 / 0.062 and 0.017 / 0.026. Each
law's blocks go into forgetting sums (:data:`LAW_FORGETTING` per block) of ``f^2, f z, z^2``,
from which :func:`_misfit` is what the best single factor over them leaves of the left sides
(``1 - r^2``: the law's shape, whatever its factor; the factors' own convergence does not enter).
When the other law's misfit is below :data:`LAW_RATIO` times the law in use's, after
:data:`LAW_SAMPLES_MIN` (discounted) blocks, the design model takes the other law
(:data:`model.LAW`) with its factor, the two swap, and the
comparison starts again. Only the valve's flows change with the law: the chamber modulus and
the force balance stay the model's. With ``rows`` other than ``force`` nothing is selected.

The same rule runs offline (:func:`flow_gain_update` then :func:`friction_update` inside the
compiled loop, after each observer update) and in the nodes (:class:`FlowGainEstimator`, the same
kernels), so eso_node and controller_node, fed the same measurements and estimates, hold the same
estimates.
"""
from __future__ import annotations

import math
from typing import Mapping

import numpy as np

from pneumatic_sim._jit import jit
from pneumatic_sim.dynamics import chamber_volumes, iso6358_flow, sqrt_reg, valve_opening
from pneumatic_sim.params import IDX

from pneumatic_control.core.model import EDGE, LAW, N_EDGES, VALVE_LAWS, DesignModel, lumped_force

_MODEL = IDX["model"]
_MODULUS = IDX["modulus"]
_A1 = IDX["_area_1"]
_A2 = IDX["_area_2"]
_HALF = IDX["_half_stroke"]
_KAPPA = IDX["kappa"]
_BETA = IDX["beta_e"]
_PS = IDX["supply_pressure"]
_PR = IDX["exhaust_pressure"]
_UMAX = IDX["u_max"]
_R = IDX["gas_constant"]
_T = IDX["temperature"]
_FLOW_K = IDX["_flow_coefficient"]
_WN_HZ = IDX["valve_natural_frequency"]
_ZETA = IDX["valve_damping"]

#: Projection bounds of the flow-gain factor (a valve 0.3x .. 3x the design model's).
THETA_BOUNDS = (0.3, 3.0)
#: Forgetting factor per sample (memory about 1 / (1 - lambda) = 500 samples, 2.5 s at 200 Hz).
#: Measured, case 1 (docs/ROBUSTNESS.md): 0.995 costs the nominal plant 1.02x RMSE (the estimate
#: follows the noise), 0.998 0.99-1.01x in cases 1-4.
FORGETTING = 0.998
#: Initial covariance of theta. The rows are dimensionless (the full-open flow is 1), of order
#: 0.05 .. 0.5 while the valve moves: with 100 a second of data settles the estimate; with 1 the
#: estimate took 1.5-1.9 s to come within 10 % and the first 2 s of case 1 cost 1.6 mm RMSE.
COVARIANCE_INIT = 100.0
#: Largest covariance (bounds the growth under forgetting while frozen or poorly excited).
COVARIANCE_MAX = 100.0
#: Smallest covariance after an update (keeps the estimate able to follow a change of the valve:
#: a clogging filter; 0 = none).
COVARIANCE_MIN = 0.0
#: Change detection (0 = off): when the estimate's error over the last ~20 updates (least squares
#: of the a-priori residuals with forgetting :data:`CHANGE_FORGETTING`, at least
#: :data:`CHANGE_MIN_INFO` of row energy) exceeds this fraction, the covariance is reset to its
#: initial value: the valve changed (a clogging filter) and old data no longer describe it.
#: Measured with 0.1 (docs/ROBUSTNESS.md): a flow_gain@5:0.7 step followed within 10 % in 0.69 s
#: instead of 2.56 s (lockstep case 1 RMSE 0.738 -> 0.593 mm), nominal unchanged, but on the
#: ``paper`` valve law cases 1 / 4 1.089 -> 1.146 / 0.994 -> 1.125 mm (case 4 then worse than
#: without adaptation, 1.047 mm): off by default.
CHANGE_THRESHOLD = 0.0
CHANGE_FORGETTING = 0.95
CHANGE_MIN_INFO = 0.2
#: Largest change of the estimate, 1/s (0.015 per sample at 200 Hz).
RATE_MAX = 3.0
#: Mean spool opening (fraction of full) below which the valve counts as closed. At 0.05 nothing
#: was learnt in the first 0.3 s of case 1 (the reference starts slowly, the valve barely opens)
#: while a x0.7 valve's error grew to 2.5 mm: 1.58x the nominal RMSE over the run; 0.02 starts
#: learning earlier (1.22x; x1.3 1.51 -> 1.13x; case 4 1.55 -> 1.26x), the nominal and the
#: ``paper`` valve law rows within 2 % of 0.05's (sweep 0.01-0.05, cases 1-4).
OPENING_MIN = 0.02
#: A chamber pressure above this factor times the design model's supply is implausible and nothing
#: is learnt: the model's supply is not the plant's (a bench without a supply sensor, its regulator
#: set above the datasheet), so the fill edge's flow cannot be fitted, or the sensor is wrong. At
#: 1.2 a 5 MPa supply under a 4 MPa model (supply not measured) taught case 1 a factor that made
#: it 6x worse than without the estimate (0.42 -> 2.61 mm); at 1.02 (2 % for sensor noise) 0.78
#: mm, still above the 0.42 mm without it: below the bound the fill edge's flow is still that of
#: the higher supply (1.0 and 0.98 gave 0.83 and 0.90 mm). With the supply measured (the
#: default) no chamber comes near the bound and nothing changes (cases 1-4, the conductance and
#: supply rows).
PRESSURE_MAX = 1.02
#: Distance from an end stop (m) within which nothing is learnt.
END_STOP_MARGIN = 0.005
#: A chamber row whose model flow is below this fraction of the full-open flow is left out.
ROW_MIN = 0.02
#: Regression rows: ``chambers`` (one row per chamber) or ``force`` (the default: one row, the
#: chambers' rows weighted by their stiffness ``b_i A_i / V_i`` and normalised by the sum of the
#: weights: the combination that is ``R3 u`` of Eq. 10, so theta fits the input gain the
#: controller divides by). On a plant whose valve law has the model's form both give the true
#: factor; on the ``paper`` valve law (a different pressure dependence) the per-chamber rows
#: disagree and their compromise is a poor ``R3``: case 1 2.03 mm (``chambers``) against 1.10 mm
#: (``force``) and 1.29 mm without adaptation.
#: ``edges``: one factor per metering edge (supply -> 1, 2 -> exhaust, 1 -> exhaust, supply -> 2),
#: each from its own chamber's row when that edge is open: a valve whose edges differ, or whose
#: law differs from the model's per edge. The scalar estimate reported is their mean.
ROW_MODES = ("chambers", "force", "edges")
ROWS = "force"
#: RK4 sub-steps of the spool model per sample.
SPOOL_SUBSTEPS = 4

#: Coulomb friction estimate (the friction feedforward's magnitude, ``coulomb_friction`` of the
#: design model; module docstring, "Friction"). Forgetting per sample: memory about 1000 samples,
#: 5 s at 200 Hz, a few reversals of the cases' references.
FRICTION_FORGETTING = 0.999
#: Smallest |observer velocity| (m/s) at which the lumped force is used: below it the piston may
#: stick (static friction, the Stribeck curve) and the observer's velocity sign may be wrong.
FRICTION_VELOCITY_MIN = 0.03
#: Samples over which the measured position must have moved by at least ``FRICTION_VELOCITY_MIN``
#: times their time, in the observer velocity's direction (the encoder sees the motion): a
#: sticking piston (stick-slip) has a lumped force anywhere within its static friction while
#: the observer's velocity lags behind it; 10 samples (50 ms) give at least 4 encoder lines at
#: 10 mm/s.
FRICTION_WINDOW = 10
#: Largest |observer acceleration| (m/s^2) at which the lumped force is used: the force balance
#: carries ``m (a - a_hat)`` of the observer's lag and any mass error, which grow with it.
FRICTION_ACCELERATION_MAX = 1.0
#: Projection bounds of the estimate, x the design model's Coulomb friction.
FRICTION_BOUNDS = (0.25, 5.0)
#: Weight (samples, discounted by the forgetting) each direction of motion needs before the
#: estimate moves from the model's value.
FRICTION_SAMPLES_MIN = 20.0
#: Largest change of the estimate per second, x the design model's Coulomb friction.
FRICTION_RATE_MAX = 5.0
#: Whether the Coulomb friction is estimated unless told (``adaptation={"friction": False}``,
#: the nodes' ``friction_adaptation``, ``--no-friction-adaptation``).
FRICTION_DEFAULT = True
#: Description of the nodes' ``friction_adaptation`` parameter.
FRICTION_HELP = ("with adaptation, the design model's Coulomb friction (the BSMC's friction "
                 "feedforward) is estimated online from the observer's lumped force "
                 "(core/adaptation.py); false: the model's own")
#: Reason codes of the friction estimate's last sample (state entry ``S_FREASON``).
FRICTION_REASONS = ("updated", "off", "zero_voltage", "implausible_pressure", "end_stop", "slow",
                    "not_moving", "accelerating")
F_UPDATED, F_OFF, F_ZERO, F_PRESSURE, F_STOP, F_SLOW, F_STILL, F_ACCEL = range(len(FRICTION_REASONS))

#: Valve-law selection (module docstring, "The valve's law"): a second recursive least squares
#: fits the flow gain on the other valve law (:data:`model.VALVE_LAWS`) from the same rows, and
#: the design model takes that law when what its best factor leaves of the flow over blocks of
#: samples is below :data:`LAW_RATIO` times the law in use's. On unless told
#: (``adaptation={"law_selection": False}``, the nodes' ``valve_law_selection``,
#: ``--no-law-selection``): on the model's own law it never switched (cases 1-4 on the study's
#: one-at-a-time rows and 300 Monte Carlo plants each, every RMSE equal to the bit), on a
#: ``paper`` valve it switched after 0.6 .. 2.6 s (docs/ROBUSTNESS.md).
LAW_SELECTION_DEFAULT = True
#: Samples summed into one block of the comparison (50 ms at 200 Hz when none is skipped). Per sample the
#: pressure noise hides the law's shape (relative errors 0.019 / 0.035 on the gas / paper law,
#: case 1 on a gas plant); over 5 samples 0.001 / 0.018, over 20 0.0004 / 0.017.
LAW_BLOCK = 10
#: Forgetting of the comparison's sums, per block (memory about 20 blocks, 1 s of learning).
LAW_FORGETTING = 0.95
#: The other law is taken when its misfit (:func:`_misfit`) is below this factor times the law in
#: use's. The smallest ratio over a run (other / in use, once 5 blocks are in), measured on the
#: gas plant with the conductance x0.4 .. x2.5 (cases 1, 3, 4; case 2 fills no block): 1.7 .. 130;
#: on the ``paper`` plant it ends at 0.00 .. 0.01. Case 4 on the ``paper`` plant switched after
#: 2.13 s with 0.1 (0.404 mm), 0.76 s with 0.25 (0.339 mm), 0.60 s with 0.4 (0.329 mm).
LAW_RATIO = 0.4
#: Blocks (discounted) each comparison needs before it may switch. With 2 case 4's nominal plant
#: switched to the ``paper`` law at 0.42 s and back at 0.57 s (0.168 -> 0.206 mm); 5 never switched
#: a gas plant; 10 switched a ``paper`` valve 0.9 .. 2.1 s later than 5 (case 4 0.329 -> 0.348 mm).
LAW_SAMPLES_MIN = 5.0
#: Description of the nodes' ``valve_law_selection`` parameter.
LAW_HELP = ("with adaptation, the design model's valve law (gas: ISO 6358, paper: orifice) is "
            "chosen online, the one whose flow gain predicts the chamber flows better "
            "(core/adaptation.py); false: the model's own")

#: Description of the nodes' ``adaptation`` parameter.
ADAPTATION_HELP = ("the design model's valve flow gain is estimated online from the measurements "
                   "(recursive least squares, core/adaptation.py; eso_node and controller_node run "
                   "the same rule on the same measurements); false: the model's own")
#: Whether the flow gain is estimated unless told: the nodes' ``adaptation`` parameter, ``simulate``,
#: ``simulate_batch``, the control stack, the robustness study and the CLI (``--no-adaptation``).
#: On: with the friction feedforward of the default gains the loop is sensitive to the input gain
#: (case 1: 0.143 mm on the exact model, 0.217 mm with the valve 2 % off it, 0.367 mm 4 % off),
#: and no bench knows its valve within a few per cent; the estimate holds case 1 at 0.16-0.17 mm
#: from x0.9 to x1.1 and costs 0.02 mm on the exact model (docs/ROBUSTNESS.md).
DEFAULT = True

#: Reason codes of the last sample (state entry ``S_REASON``); 0 = the estimate was updated.
REASONS = ("updated", "off", "zero_voltage", "valve_closed", "saturated", "end_stop",
           "implausible_pressure", "no_flow")
R_UPDATED, R_OFF, R_ZERO, R_CLOSED, R_SAT, R_STOP, R_PRESSURE, R_NOFLOW = range(len(REASONS))

# configuration vector (cfg) and state vector (state) layouts
C_ENABLED, C_LAMBDA, C_PMAX, C_LO, C_HI, C_RATE, C_OPEN, C_MARGIN, C_ROW, C_BASE_C, C_BASE_G, C_FORCE, C_P0, C_PMIN, C_CHANGE = range(15)
#: friction estimate: enabled, forgetting, velocity min m/s, acceleration max m/s^2, bounds N,
#: rate N/s, weight (samples) each direction needs, the design model's Coulomb friction N
C_FRIC, C_FLAMBDA, C_FVMIN, C_FAMAX, C_FLO, C_FHI, C_FRATE, C_FWMIN, C_FC0 = range(15, 24)
#: valve-law selection: enabled, the model's own law (0 gas, 1 paper), ratio, forgetting, weight
C_LAW, C_LAW0, C_LRATIO, C_LLAMBDA, C_LWMIN = range(24, 29)
N_CFG = 29
S_THETA, S_COV, S_XV, S_DXV, S_REASON, S_UPDATES, S_FROZEN = range(7)
S_EDGE = 7  #: ``edges`` mode: the four edge factors (order of ``model.EDGE``), then their covariances
S_EDGE_COV = 11
S_DNUM, S_DDEN, S_CHANGES = 15, 16, 17  #: change detector: short-memory sums, resets so far
#: friction estimate: Coulomb friction N, the weight and the mean lumped force (N) moving out
#: (v > 0) and in (v < 0), reason, updates
S_FC, S_FWP, S_FMP, S_FWN, S_FMN, S_FREASON, S_FUPDATES = range(18, 25)
#: friction estimate: positions seen (m, a ring of :data:`FRICTION_WINDOW`), how many so far
S_FRING = 25
S_FSEEN = S_FRING + FRICTION_WINDOW
#: valve-law selection: the law in use (0 gas, 1 paper), the other law's estimate and covariance,
#: the comparison's weight (discounted blocks), switches
S_LAW = S_FSEEN + 1
S_ALT_THETA, S_ALT_COV, S_LW, S_LSWITCHES = range(S_LAW + 1, S_LAW + 5)
#: valve-law selection: forgetting sums of the blocks' f^2, f z, z^2, law in use then the other
S_FFA = S_LSWITCHES + 1
S_FFB = S_FFA + 3
#: valve-law selection: the block's sums of row and left side, law in use then the other, and
#: how many samples it has
S_BFA, S_BZA, S_BFB, S_BZB, S_LCOUNT = range(S_FFB + 3, S_FFB + 8)
N_STATE = S_LCOUNT + 1
_C = IDX["sonic_conductance"]
_G = IDX["paper_flow_gain"]
_FC = IDX["coulomb_friction"]


def config(model: DesignModel, *, enabled: bool = True, forgetting: float = FORGETTING,
           covariance_max: float = COVARIANCE_MAX, bounds: tuple[float, float] = THETA_BOUNDS,
           rate_max: float = RATE_MAX, opening_min: float = OPENING_MIN,
           end_stop_margin: float = END_STOP_MARGIN, row_min: float = ROW_MIN,
           rows: str = ROWS, covariance_init: float = COVARIANCE_INIT,
           covariance_min: float = COVARIANCE_MIN, change_threshold: float = CHANGE_THRESHOLD,
           friction: bool = FRICTION_DEFAULT, friction_forgetting: float = FRICTION_FORGETTING,
           friction_velocity_min: float = FRICTION_VELOCITY_MIN,
           friction_acceleration_max: float = FRICTION_ACCELERATION_MAX,
           friction_bounds: tuple[float, float] = FRICTION_BOUNDS,
           friction_rate_max: float = FRICTION_RATE_MAX,
           friction_samples_min: float = FRICTION_SAMPLES_MIN,
           law_selection: bool = LAW_SELECTION_DEFAULT, law_ratio: float = LAW_RATIO,
           law_forgetting: float = LAW_FORGETTING,
           law_samples_min: float = LAW_SAMPLES_MIN) -> np.ndarray:
    """The configuration vector of :func:`flow_gain_update` and :func:`friction_update` for
    ``model`` (validated). ``enabled``: the flow-gain estimate; ``friction``: the Coulomb friction
    estimate (off whatever is asked when the design model has no Coulomb friction: its bounds are
    factors on it); ``law_selection``: with the flow-gain estimate (not ``rows: edges``), the valve
    law too."""
    lo, hi = (float(b) for b in bounds)
    checks = ((0.0 < forgetting <= 1.0, f"forgetting must be in (0, 1], got {forgetting}"),
              (covariance_max > 0.0, f"covariance_max must be > 0, got {covariance_max}"),
              (0.0 < lo <= 1.0 <= hi, f"bounds must satisfy 0 < lo <= 1 <= hi, got {bounds}"),
              (rate_max > 0.0, f"rate_max must be > 0 1/s, got {rate_max}"),
              (0.0 <= opening_min < 1.0, f"opening_min must be in [0, 1), got {opening_min}"),
              (end_stop_margin >= 0.0, f"end_stop_margin must be >= 0 m, got {end_stop_margin}"),
              (row_min >= 0.0, f"row_min must be >= 0, got {row_min}"),
              (0.0 < covariance_init <= covariance_max,
               f"covariance_init must be in (0, covariance_max], got {covariance_init}"),
              (0.0 <= covariance_min <= covariance_max,
               f"covariance_min must be in [0, covariance_max], got {covariance_min}"),
              (change_threshold >= 0.0, f"change_threshold must be >= 0, got {change_threshold}"))
    for ok, msg in checks:
        if not ok or not all(math.isfinite(v) for v in (forgetting, covariance_max, lo, hi, rate_max,
                                                         opening_min, end_stop_margin, row_min,
                                                         covariance_init, covariance_min,
                                                         change_threshold)):
            raise ValueError(msg if not ok else "adaptation settings must be finite")
    if rows not in ROW_MODES:
        raise ValueError(f"rows must be one of {list(ROW_MODES)}, got {rows!r}")
    p = model.params
    flow = [1.0 if enabled else 0.0, forgetting, covariance_max, lo, hi, rate_max,
            opening_min, end_stop_margin, row_min, p.sonic_conductance, p.paper_flow_gain,
            float(ROW_MODES.index(rows)), covariance_init, covariance_min, change_threshold]
    return np.array(flow + _friction_config(p.coulomb_friction, friction, friction_forgetting,
                                            friction_velocity_min, friction_acceleration_max,
                                            friction_bounds, friction_rate_max,
                                            friction_samples_min)
                    + _law_config(p.model, enabled and rows == "force" and bool(law_selection),
                                  law_ratio, law_forgetting, law_samples_min))


def _law_config(own: str, enabled: bool, ratio: float, forgetting: float,
                samples_min: float) -> list[float]:
    """The valve-law part of :func:`config` (validated)."""
    if not all(math.isfinite(v) for v in (ratio, forgetting, samples_min)):
        raise ValueError("law selection settings must be finite")
    for ok, msg in ((0.0 < ratio <= 1.0, f"law_ratio must be in (0, 1], got {ratio}"),
                    (0.0 < forgetting < 1.0, f"law_forgetting must be in (0, 1), got {forgetting}"),
                    (samples_min >= 1.0, f"law_samples_min must be >= 1, got {samples_min}")):
        if not ok:
            raise ValueError(msg)
    return [1.0 if enabled else 0.0, float(VALVE_LAWS.index(own)), ratio, forgetting, samples_min]


def _friction_config(fc: float, enabled: bool, forgetting: float, velocity_min: float,
                     acceleration_max: float, bounds: tuple[float, float], rate_max: float,
                     samples_min: float) -> list[float]:
    """The friction part of :func:`config` (validated; bounds and rate in N from factors)."""
    lo, hi = (float(b) for b in bounds)
    values = (forgetting, velocity_min, acceleration_max, lo, hi, rate_max, samples_min)
    checks = ((0.0 < forgetting <= 1.0, f"friction_forgetting must be in (0, 1], got {forgetting}"),
              (velocity_min > 0.0, f"friction_velocity_min must be > 0 m/s, got {velocity_min}"),
              (acceleration_max > 0.0,
               f"friction_acceleration_max must be > 0 m/s^2, got {acceleration_max}"),
              (0.0 <= lo <= 1.0 <= hi, f"friction_bounds must satisfy 0 <= lo <= 1 <= hi, got {bounds}"),
              (rate_max > 0.0, f"friction_rate_max must be > 0 (x the model's per s), got {rate_max}"),
              (samples_min >= 1.0, f"friction_samples_min must be >= 1, got {samples_min}"))
    if not all(math.isfinite(v) for v in values):
        raise ValueError("friction adaptation settings must be finite")
    for ok, msg in checks:
        if not ok:
            raise ValueError(msg)
    on = bool(enabled) and fc > 0.0
    return [1.0 if on else 0.0, forgetting, velocity_min, acceleration_max, lo * fc, hi * fc,
            rate_max * fc, samples_min, fc]


def settings(adaptation: "bool | None | Mapping[str, float]") -> dict | None:
    """An ``adaptation=`` value as keywords of :func:`config`: None when off (False or None),
    ``{}`` (the defaults) for True, the mapping's items for a mapping (adaptation on with these
    settings: ``{"friction": False}`` estimates the flow gain alone, ``{"enabled": False}`` the
    Coulomb friction alone)."""
    if adaptation is None or adaptation is False:
        return None
    if isinstance(adaptation, Mapping):
        return dict(adaptation)
    return {}


def choice(adaptation: bool, friction: bool = FRICTION_DEFAULT,
           law_selection: bool = LAW_SELECTION_DEFAULT) -> "bool | dict":
    """The ``adaptation=`` value of the switches the nodes and the CLI have: ``adaptation``
    (every estimate; False: none) and, under it, ``friction`` (the Coulomb friction estimate) and
    ``law_selection`` (the valve law)."""
    if not adaptation:
        return False
    out = {}
    if bool(friction) != FRICTION_DEFAULT:
        out["friction"] = bool(friction)
    if bool(law_selection) != LAW_SELECTION_DEFAULT:
        out["law_selection"] = bool(law_selection)
    return out or True


def law_selection_on(adaptation: "bool | None | Mapping[str, float]") -> bool:
    """Whether an ``adaptation=`` value selects the valve law (the flow-gain estimate on, in its
    ``force`` rows)."""
    s = settings(adaptation)
    return (s is not None and bool(s.get("enabled", True)) and s.get("rows", ROWS) == "force"
            and bool(s.get("law_selection", LAW_SELECTION_DEFAULT)))


def friction_on(adaptation: "bool | None | Mapping[str, float]") -> bool:
    """Whether an ``adaptation=`` value estimates the Coulomb friction (for a design model that
    has some)."""
    s = settings(adaptation)
    return s is not None and bool(s.get("friction", FRICTION_DEFAULT))


def config_for(model: DesignModel, adaptation: "bool | None | Mapping[str, float]") -> np.ndarray:
    """:func:`config` of an ``adaptation=`` value (:func:`settings`; off: both estimates off)."""
    s = settings(adaptation)
    return config(model, enabled=False, friction=False) if s is None else config(model, **s)


@jit
def initial_state(cfg: np.ndarray) -> np.ndarray:
    """Estimator state at reset: theta 1 (the design model), the configured initial covariance,
    spool at rest in its centre."""
    s = np.zeros(N_STATE)
    s[S_THETA] = 1.0
    s[S_COV] = cfg[C_P0]
    s[S_REASON] = float(R_OFF)
    for i in range(N_EDGES):
        s[S_EDGE + i] = 1.0
        s[S_EDGE_COV + i] = cfg[C_P0]
    s[S_FC] = cfg[C_FC0]
    s[S_FREASON] = float(F_OFF)
    s[S_LAW] = cfg[C_LAW0]
    s[S_ALT_THETA] = 1.0
    s[S_ALT_COV] = cfg[C_P0]
    return s


@jit
def _spool_f(xv: float, dxv: float, us: float, wn: float, zeta: float) -> tuple:
    return dxv, wn * wn * (us - xv) - 2.0 * zeta * wn * dxv


@jit
def spool_interval(state: np.ndarray, u: float, dt: float, P: np.ndarray) -> tuple:
    """Advance the spool model (``state[S_XV], state[S_DXV]``) over ``dt`` holding ``u`` (V);
    returns (mean opening over the interval, its smallest and largest sub-step value, mean spool
    position V) by the trapezoid rule over the sub-steps."""
    umax = P[_UMAX]
    us = min(max(u, -umax), umax)
    wn = 2.0 * math.pi * P[_WN_HZ]
    zeta = P[_ZETA]
    h = dt / SPOOL_SUBSTEPS
    a = state[S_XV]
    b = state[S_DXV]
    o = valve_opening(a, P)
    lo = o
    hi = o
    acc = 0.5 * o
    accx = 0.5 * a
    for i in range(SPOOL_SUBSTEPS):
        k1a, k1b = _spool_f(a, b, us, wn, zeta)
        k2a, k2b = _spool_f(a + 0.5 * h * k1a, b + 0.5 * h * k1b, us, wn, zeta)
        k3a, k3b = _spool_f(a + 0.5 * h * k2a, b + 0.5 * h * k2b, us, wn, zeta)
        k4a, k4b = _spool_f(a + h * k3a, b + h * k3b, us, wn, zeta)
        a += h / 6.0 * (k1a + 2.0 * k2a + 2.0 * k3a + k4a)
        b += h / 6.0 * (k1b + 2.0 * k2b + 2.0 * k3b + k4b)
        if a > umax:  # spool travel limits, as the plant's
            a = umax
            b = min(b, 0.0)
        elif a < -umax:
            a = -umax
            b = max(b, 0.0)
        o = valve_opening(a, P)
        lo = min(lo, o)
        hi = max(hi, o)
        w = 0.5 if i == SPOOL_SUBSTEPS - 1 else 1.0
        acc += w * o
        accx += w * a
    state[S_XV] = a
    state[S_DXV] = b
    return acc / SPOOL_SUBSTEPS, lo, hi, accx / SPOOL_SUBSTEPS


@jit
def unit_flows(P: np.ndarray, law: float, p1: float, p2: float, opening: float, xv: float,
               base_c: float, base_g: float) -> tuple:
    """The design model's volume flows (m^3/s) into chambers 1 and 2 on valve law ``law`` (0
    ``gas``, 1 ``paper``) at the base conductance (theta = 1), pressures ``p1, p2`` (Pa) and mean
    opening ``opening`` (fraction, signed; the ``paper`` law uses the mean spool position ``xv``,
    V), with the model's (measured) supply. Also returns the full-open reference flow that scales
    the rows."""
    ps = P[_PS]
    pr = P[_PR]
    if law == 0.0:
        rt = P[_R] * P[_T]
        if opening >= 0.0:
            q1 = iso6358_flow(ps, p1, base_c, P) * rt / p1
            q2 = -iso6358_flow(p2, pr, base_c, P) * rt / p2
        else:
            q1 = -iso6358_flow(p1, pr, base_c, P) * rt / p1
            q2 = iso6358_flow(ps, p2, base_c, P) * rt / p2
        ref = base_c * P[_FLOW_K] * rt
        a = abs(opening)
        return q1 * a, q2 * a, ref
    delta = 1.0e-3 * ps
    if xv >= 0.0:
        q1 = base_g * sqrt_reg(ps - p1, delta)
        q2 = -base_g * sqrt_reg(p2 - pr, delta)
    else:
        q1 = -base_g * sqrt_reg(p1 - pr, delta)
        q2 = base_g * sqrt_reg(ps - p2, delta)
    ref = base_g * math.sqrt(ps) * P[_UMAX]
    a = abs(xv)
    return q1 * a, q2 * a, ref


@jit
def _rows(P: np.ndarray, cfg: np.ndarray, law: float, p1: float, p2: float, mean_o: float,
          mean_xv: float, z1: float, z2: float, w1: float, w2: float, dt: float) -> tuple:
    """The regression rows ``(f1, z1, f2, z2)`` of valve law ``law`` (scaled by its full-open
    flow; one stiffness-weighted row in ``f1, z1`` in the ``force`` mode, ``f2 = z2 = 0``) from the
    measured left sides ``z1, z2`` (m^3); and whether any row carries flow (:data:`ROW_MIN`)."""
    q1, q2, ref = unit_flows(P, law, p1, p2, mean_o, mean_xv, cfg[C_BASE_C], cfg[C_BASE_G])
    scale = 1.0 / (ref * dt)
    f1 = q1 * dt * scale
    f2 = q2 * dt * scale
    z1 *= scale
    z2 *= scale
    flows = abs(f1) >= cfg[C_ROW] or abs(f2) >= cfg[C_ROW]
    if cfg[C_FORCE] == 1.0:  # one row: the stiffness-weighted sum, R3 u of Eq. (10) (per m)
        wn = 1.0 / (w1 + w2)
        f1 = (w1 * f1 - w2 * f2) * wn
        z1 = (w1 * z1 - w2 * z2) * wn
        f2 = 0.0
        z2 = 0.0
    return f1, z1, f2, z2, flows


@jit
def _rls(theta: float, cov: float, cfg: np.ndarray, f1: float, z1: float, f2: float, z2: float,
         dt: float) -> tuple:
    """One recursive least-squares step of a factor ``theta`` from the prior covariance ``cov``
    (already discounted) over the rows at least :data:`ROW_MIN`, the covariance floored, the step
    bounded (:data:`RATE_MAX`) and projected (:data:`THETA_BOUNDS`). Returns (theta, covariance)."""
    t = theta
    for k in range(2):
        f = f1 if k == 0 else f2
        z = z1 if k == 0 else z2
        if abs(f) < cfg[C_ROW]:
            continue
        gain = cov * f / (1.0 + f * cov * f)
        t += gain * (z - f * t)
        cov -= gain * f * cov
    cov = max(cov, cfg[C_PMIN])
    step = cfg[C_RATE] * dt
    t = min(max(t, theta - step), theta + step)
    t = min(max(t, cfg[C_LO]), cfg[C_HI])
    return t, cov


@jit
def _misfit(state: np.ndarray, first: int) -> float:
    """What a least-squares factor on one law leaves of its blocks' left sides (1 - r^2 of the
    sums at ``first``: f^2, f z, z^2); 1 without data."""
    ff, fz, zz = state[first], state[first + 1], state[first + 2]
    if ff <= 0.0 or zz <= 0.0:
        return 1.0
    return max(zz - fz * fz / ff, 0.0) / zz


@jit
def _select_law(state: np.ndarray, cfg: np.ndarray, P: np.ndarray, f: float, z: float,
                p1: float, p2: float, mean_o: float, mean_xv: float, z1: float, z2: float,
                w1: float, w2: float, dt: float) -> None:
    """The other valve law's estimate and the comparison of the two laws (module docstring, "The
    valve's law") after the law in use's update on its row ``f, z``; switches the valve law of
    ``P`` (:data:`model.LAW`) when the other predicts the blocks' flow better."""
    alt = 1.0 - state[S_LAW]
    fa, za, _, _, flows = _rows(P, cfg, alt, p1, p2, mean_o, mean_xv, z1, z2, w1, w2, dt)
    if not flows or abs(fa) < cfg[C_ROW] or abs(f) < cfg[C_ROW]:
        state[S_LCOUNT] = 0.0  # a sample only the law in use fits ends the block
        return
    cov = min(state[S_ALT_COV] / cfg[C_LAMBDA], cfg[C_PMAX])
    state[S_ALT_THETA], state[S_ALT_COV] = _rls(state[S_ALT_THETA], cov, cfg, fa, za, 0.0, 0.0, dt)
    if state[S_LCOUNT] == 0.0:
        state[S_BFA] = 0.0
        state[S_BZA] = 0.0
        state[S_BFB] = 0.0
        state[S_BZB] = 0.0
    state[S_BFA] += f
    state[S_BZA] += z
    state[S_BFB] += fa
    state[S_BZB] += za
    state[S_LCOUNT] += 1.0
    if state[S_LCOUNT] < LAW_BLOCK:
        return
    state[S_LCOUNT] = 0.0
    lam = cfg[C_LLAMBDA]
    for first, bf, bz in ((S_FFA, state[S_BFA], state[S_BZA]), (S_FFB, state[S_BFB], state[S_BZB])):
        state[first] = lam * state[first] + bf * bf  # each law's block sums, least squares
        state[first + 1] = lam * state[first + 1] + bf * bz
        state[first + 2] = lam * state[first + 2] + bz * bz
    state[S_LW] = lam * state[S_LW] + 1.0
    if state[S_LW] >= cfg[C_LWMIN] and _misfit(state, S_FFB) < cfg[C_LRATIO] * _misfit(state, S_FFA):
        t_in, c_in = state[S_THETA], state[S_COV]
        state[S_THETA] = state[S_ALT_THETA]
        state[S_COV] = state[S_ALT_COV]
        state[S_ALT_THETA] = t_in
        state[S_ALT_COV] = c_in
        for i in range(S_FFA, S_FFA + 6):
            state[i] = 0.0
        state[S_LW] = 0.0
        state[S_LAW] = alt
        state[S_LSWITCHES] += 1.0
        P[LAW] = alt


@jit
def flow_gain_update(state: np.ndarray, cfg: np.ndarray, P: np.ndarray,
                     ya: float, p1a: float, p2a: float, yb: float, p1b: float, p2b: float,
                     u: float, dt: float) -> float:
    """One sample of the estimator in place: the interval from measurement ``a`` to measurement
    ``b`` with the voltage ``u`` (V) held over it (``b``'s ``applied_voltage``). ``P`` is the
    design model's packed vector (its supply is used; its flow gain is not read). Writes the
    estimate into ``P`` (the conductance and the ``paper`` gain, each times its law's factor; with
    law selection also the valve law in use) and returns the factor of the law in use."""
    theta = state[S_THETA]
    mean_o, lo_o, hi_o, mean_xv = spool_interval(state, u, dt, P)
    if cfg[C_ENABLED] == 0.0:
        state[S_REASON] = R_OFF
        return theta
    reason = R_UPDATED
    ps = P[_PS]
    pr = P[_PR]
    umax = P[_UMAX]
    h = P[_HALF]
    ok_p = True
    for p in (p1a, p2a, p1b, p2b):
        if not (math.isfinite(p) and 0.5 * pr <= p <= PRESSURE_MAX * ps):
            ok_p = False
    if u == 0.0:
        reason = R_ZERO
    elif not ok_p or not (math.isfinite(ya) and math.isfinite(yb)):
        reason = R_PRESSURE
    elif abs(u) >= umax * (1.0 - 1.0e-9):
        reason = R_SAT
    elif abs(ya) > h - cfg[C_MARGIN] or abs(yb) > h - cfg[C_MARGIN]:
        reason = R_STOP
    elif abs(mean_o) < cfg[C_OPEN] or lo_o * hi_o < 0.0 or lo_o == 0.0 or hi_o == 0.0:
        reason = R_CLOSED
    if reason != R_UPDATED:
        state[S_REASON] = reason
        state[S_FROZEN] += 1.0
        return theta
    p1 = 0.5 * (p1a + p1b)
    p2 = 0.5 * (p2a + p2b)
    ym = 0.5 * (ya + yb)
    v1, v2 = chamber_volumes(ym, P)
    dy = yb - ya
    if P[_MODEL] == 0.0 or P[_MODULUS] == 0.0:
        n = P[_KAPPA]
        z1 = v1 / n * math.log(p1b / p1a) + P[_A1] * dy
        z2 = v2 / n * math.log(p2b / p2a) - P[_A2] * dy
        w1 = P[_KAPPA] * p1 * P[_A1] / v1  # the chambers' stiffness (force mode)
        w2 = P[_KAPPA] * p2 * P[_A2] / v2
    else:
        z1 = v1 / P[_BETA] * (p1b - p1a) + P[_A1] * dy
        z2 = v2 / P[_BETA] * (p2b - p2a) - P[_A2] * dy
        w1 = P[_BETA] * P[_A1] / v1
        w2 = P[_BETA] * P[_A2] / v2
    if cfg[C_FORCE] == 2.0:  # edges: each row updates the factor of the edge it flows through
        f1, z1e, f2, z2e, flows = _rows(P, cfg, cfg[C_LAW0], p1, p2, mean_o, mean_xv, z1, z2,
                                        w1, w2, dt)
        if not flows:
            state[S_REASON] = R_NOFLOW
            state[S_FROZEN] += 1.0
            return theta
        first = 0 if mean_o >= 0.0 else 2
        total = 0.0
        for k in range(2):
            f = f1 if k == 0 else f2
            z = z1e if k == 0 else z2e
            i = first + k
            if abs(f) >= cfg[C_ROW]:
                c = min(state[S_EDGE_COV + i] / cfg[C_LAMBDA], cfg[C_PMAX])
                t, c = _rls(state[S_EDGE + i], c, cfg, f, z, 0.0, 0.0, dt)
                state[S_EDGE + i] = t
                state[S_EDGE_COV + i] = c
                P[EDGE + i] = t
        for i in range(N_EDGES):
            total += state[S_EDGE + i]
        state[S_THETA] = total / N_EDGES
        state[S_REASON] = R_UPDATED
        state[S_UPDATES] += 1.0
        return state[S_THETA]
    f1, zr1, f2, zr2, flows = _rows(P, cfg, state[S_LAW], p1, p2, mean_o, mean_xv, z1, z2, w1, w2,
                                    dt)
    if not flows:
        state[S_REASON] = R_NOFLOW
        state[S_FROZEN] += 1.0
        return theta
    cov = min(state[S_COV] / cfg[C_LAMBDA], cfg[C_PMAX])
    if cfg[C_CHANGE] > 0.0:
        state[S_DNUM] *= CHANGE_FORGETTING
        state[S_DDEN] *= CHANGE_FORGETTING
        for k in range(2):
            f = f1 if k == 0 else f2
            if abs(f) >= cfg[C_ROW]:
                state[S_DNUM] += (zr1 if k == 0 else zr2) * f - f * f * theta
                state[S_DDEN] += f * f
        if (state[S_DDEN] >= CHANGE_MIN_INFO
                and abs(state[S_DNUM] / state[S_DDEN]) > cfg[C_CHANGE] * abs(theta)):
            cov = max(cov, cfg[C_P0])
            state[S_DNUM] = 0.0
            state[S_DDEN] = 0.0
            state[S_CHANGES] += 1.0
    t, cov = _rls(theta, cov, cfg, f1, zr1, f2, zr2, dt)
    state[S_THETA] = t
    state[S_COV] = cov
    state[S_REASON] = R_UPDATED
    state[S_UPDATES] += 1.0
    if cfg[C_LAW] != 0.0:
        _select_law(state, cfg, P, f1, zr1, p1, p2, mean_o, mean_xv, z1, z2, w1, w2, dt)
        t = state[S_THETA]
        gas_t, paper_t = (t, state[S_ALT_THETA]) if state[S_LAW] == 0.0 else (state[S_ALT_THETA], t)
        P[_C] = cfg[C_BASE_C] * gas_t
        P[_G] = cfg[C_BASE_G] * paper_t
        return t
    P[_C] = cfg[C_BASE_C] * t
    P[_G] = cfg[C_BASE_G] * t
    return t


@jit
def friction_update(state: np.ndarray, cfg: np.ndarray, P: np.ndarray, y: float, p1: float,
                    p2: float, velocity: float, acceleration: float, u: float, dt: float) -> float:
    """One sample of the Coulomb friction estimate in place (module docstring, "Friction"): the
    measurement ``y`` (m), ``p1, p2`` (Pa) and the observer's ``velocity`` (m/s) and
    ``acceleration`` (m/s^2) for it, ``u`` the voltage held over the ``dt`` s that ended at it.
    Writes the estimate into ``P``'s ``coulomb_friction`` and returns it (N)."""
    fc = state[S_FC]
    if cfg[C_FRIC] == 0.0:
        state[S_FREASON] = F_OFF
        return fc
    seen = int(state[S_FSEEN])
    slot = S_FRING + seen % FRICTION_WINDOW
    moved = y - state[slot] if seen >= FRICTION_WINDOW else 0.0  # over FRICTION_WINDOW samples
    state[slot] = y
    state[S_FSEEN] = seen + 1.0
    reason = F_UPDATED
    pr = P[_PR]
    ok = math.isfinite(y) and math.isfinite(velocity) and math.isfinite(acceleration)
    for p in (p1, p2):
        if not (math.isfinite(p) and 0.5 * pr <= p <= PRESSURE_MAX * P[_PS]):
            ok = False
    if u == 0.0:
        reason = F_ZERO
    elif not ok:
        reason = F_PRESSURE
    elif abs(y) > P[_HALF] - cfg[C_MARGIN]:
        reason = F_STOP
    elif abs(velocity) < cfg[C_FVMIN]:
        reason = F_SLOW
    elif moved * velocity <= 0.0 or abs(moved) < cfg[C_FVMIN] * FRICTION_WINDOW * dt:
        reason = F_STILL
    elif abs(acceleration) > cfg[C_FAMAX]:
        reason = F_ACCEL
    if reason != F_UPDATED:
        state[S_FREASON] = reason
        return fc
    force = lumped_force(P, p1, p2, velocity, acceleration)
    lam = cfg[C_FLAMBDA]
    iw, im = (S_FWP, S_FMP) if velocity > 0.0 else (S_FWN, S_FMN)
    w = lam * state[iw] + 1.0  # the direction's forgetting mean (the other's kept as it is)
    state[im] += (force - state[im]) / w
    state[iw] = w
    state[S_FREASON] = F_UPDATED
    state[S_FUPDATES] += 1.0
    if state[S_FWP] < cfg[C_FWMIN] or state[S_FWN] < cfg[C_FWMIN]:
        return fc  # not both directions seen yet: the model's value stays
    new = 0.5 * (state[S_FMP] - state[S_FMN])
    step = cfg[C_FRATE] * dt
    new = min(max(new, fc - step), fc + step)
    new = min(max(new, cfg[C_FLO]), cfg[C_FHI])
    state[S_FC] = new
    P[_FC] = new
    return new


class FlowGainEstimator:
    """The flow-gain estimate of one design model, updated from consecutive measurements.

    Args:
        model: the design model whose flow gain is estimated and written (in place, each sample).
        enabled: False: :meth:`update` only tracks the spool model; the model keeps its gain.
        **settings: see :func:`config`.
    """

    def __init__(self, model: DesignModel, *, enabled: bool = True, **settings: float) -> None:
        self.model = model
        self.cfg = config(model, enabled=enabled, **settings)
        self.state = initial_state(self.cfg)
        self._last: tuple[float, float, float] | None = None
        self._interval = False  # update() has just taken an interval (update_friction may run)
        self.reset()

    @property
    def enabled(self) -> bool:
        return bool(self.cfg[C_ENABLED])

    @property
    def value(self) -> float:
        """The flow-gain factor in use (1 = the design model's valve)."""
        return float(self.state[S_THETA])

    @property
    def reason(self) -> str:
        """What the last sample did (:data:`REASONS`)."""
        return REASONS[int(self.state[S_REASON])]

    @property
    def updates(self) -> int:
        return int(self.state[S_UPDATES])

    @property
    def frozen(self) -> int:
        return int(self.state[S_FROZEN])

    @property
    def valve_law(self) -> str:
        """The valve law in use (:data:`model.VALVE_LAWS`; the design model's own unless law
        selection switched it)."""
        return VALVE_LAWS[int(self.state[S_LAW])]

    @property
    def law_switches(self) -> int:
        """How often law selection switched the valve law since the reset."""
        return int(self.state[S_LSWITCHES])

    @property
    def friction_enabled(self) -> bool:
        return bool(self.cfg[C_FRIC])

    @property
    def friction(self) -> float:
        """The Coulomb friction in use, N (the design model's until both directions are seen)."""
        return float(self.state[S_FC])

    @property
    def friction_reason(self) -> str:
        """What the friction estimate's last sample did (:data:`FRICTION_REASONS`)."""
        return FRICTION_REASONS[int(self.state[S_FREASON])]

    @property
    def friction_updates(self) -> int:
        return int(self.state[S_FUPDATES])

    def reset(self) -> None:
        """Back to the design model's valve (theta 1) and Coulomb friction, covariance, friction
        means and spool model reset; the next measurement only starts a new interval."""
        self.state[:] = initial_state(self.cfg)
        self._last = None
        self._interval = False
        self.model.set_flow_gain(1.0)
        self.model.set_edge_gains((1.0,) * N_EDGES)
        self.model.set_valve_law(self.model.params.model)
        self.model.set_coulomb_friction(self.model.params.coulomb_friction)

    def restart(self) -> None:
        """Keep the estimates, forget the last measurement (after a gap or an observer reset: the
        next interval starts at the next measurement, the friction estimate's window of positions
        fills again); the spool model restarts at rest."""
        self._last = None
        self._interval = False
        self.state[S_XV] = 0.0
        self.state[S_DXV] = 0.0
        self.state[S_FSEEN] = 0.0

    def status(self) -> dict[str, float | int | str]:
        """Key figures for ``/diagnostics``."""
        out: dict[str, float | int | str] = {
            "flow gain estimate (x the model's)": self.value, "flow gain last sample": self.reason,
            "flow gain updates": self.updates, "flow gain frozen samples": self.frozen,
            "flow gain covariance (1)": float(self.state[S_COV])}
        if self.cfg[C_LAW]:
            out.update({"valve law in use": self.valve_law, "valve law switches": self.law_switches})
        if self.friction_enabled:
            out.update({"coulomb friction estimate (N)": self.friction,
                        "coulomb friction last sample": self.friction_reason,
                        "coulomb friction updates": self.friction_updates})
        return out

    def update(self, position: float, pressure_1: float, pressure_2: float, applied_voltage: float,
               dt: float) -> float:
        """One measurement: ``applied_voltage`` is the voltage held over the ``dt`` that ended at
        it. Returns the estimate in use from now on."""
        if self._last is None:
            self._last = (float(position), float(pressure_1), float(pressure_2))
            self._interval = False
            return self.value
        ya, p1a, p2a = self._last
        flow_gain_update(self.state, self.cfg, self.model.array, ya, p1a, p2a, float(position),
                         float(pressure_1), float(pressure_2), float(applied_voltage), float(dt))
        self._last = (float(position), float(pressure_1), float(pressure_2))
        self._interval = True
        return self.value

    def update_friction(self, position: float, pressure_1: float, pressure_2: float,
                        velocity: float, acceleration: float, applied_voltage: float,
                        dt: float) -> float:
        """The Coulomb friction estimate for the measurement just given to :meth:`update` and the
        observer's ``velocity`` (m/s) and ``acceleration`` (m/s^2) for it (the offline loop's
        order: flow gain, then friction). Nothing on the measurement that only started an
        interval. Returns the Coulomb friction in use from now on, N."""
        if self._interval:
            self._interval = False
            friction_update(self.state, self.cfg, self.model.array, float(position),
                            float(pressure_1), float(pressure_2), float(velocity),
                            float(acceleration), float(applied_voltage), float(dt))
        return self.friction
