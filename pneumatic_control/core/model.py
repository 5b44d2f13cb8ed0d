"""The controller's design model: the terms R1, R2, R3 of Eq. (10).

With ``x = (y, dy/dt, d2y/dt2)`` the paper writes the cylinder as a chain of integrators
(Eq. 10)::

    dx3/dt = R1 x2 + R2 x3 + R3 u + xi
    R1 = -(beta1 A1^2 / (V01 + A1 y) + beta2 A2^2 / (V02 - A2 y)) / m
    R2 = -b_p / m
    R3 = (beta1 A1 / (V01 + A1 y) g R11 + beta2 A2 / (V02 - A2 y) g R22) / m

(Eq. 10 prints ``R1, R2`` inside ``R3``; they are ``R11, R22`` of Eqs. 8-9.) ``R11, R22`` and so
``R3`` depend on the sign of ``u``; both branches are positive (a positive voltage fills chamber 1
and empties chamber 2; a negative one does the reverse), so the sign of ``u`` equals the sign of
the control law's numerator and each controller picks the branch from it (see ``controllers``).

``beta_i`` is ``kappa p_i`` (adiabatic gas modulus) or a constant ``beta_e``.

Two flow laws give ``g R11`` and ``g R22`` (volume flow per volt):
    * ``paper``: Eqs. (4)-(9), ``g sqrt(ps - p1)`` etc.
    * ``gas`` (default when the plant is the ``gas`` model): the plant's own ISO 6358 mass flow per
      volt at full-open slope, divided by the chamber density ``p / (R T)``, so that ``beta/V * q``
      equals the polytropic chamber law ``n R T / V * qm``. Same structure as Eq. (10), consistent
      with the plant it controls.

The model is a :class:`~pneumatic_sim.params.PlantParams` (the controller's belief about the
plant; it can differ from the simulated plant for robustness studies).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from pneumatic_sim._jit import jit

from pneumatic_sim.dynamics import chamber_volumes, iso6358_flow, sqrt_reg
from pneumatic_sim.params import ARRAY_FIELDS, IDX, PlantParams


_MODEL = IDX["model"]
_MODULUS = IDX["modulus"]
_A1 = IDX["_area_1"]
_A2 = IDX["_area_2"]
_M = IDX["mass"]
_B = IDX["viscous_friction"]
_KAPPA = IDX["kappa"]
_BETA = IDX["beta_e"]
_PS = IDX["supply_pressure"]
_PR = IDX["exhaust_pressure"]
_C = IDX["sonic_conductance"]
_UMAX = IDX["u_max"]
_G = IDX["paper_flow_gain"]
_R = IDX["gas_constant"]
_T = IDX["temperature"]
_PA = IDX["ambient_pressure"]
_FC = IDX["coulomb_friction"]

#: A design model's packed vector is the plant's (``PlantParams.to_array``) followed by four
#: factors on the valve's metering edges (1 = the law as written), in this order: supply -> 1
#: and 2 -> exhaust (``u >= 0``), 1 -> exhaust and supply -> 2 (``u < 0``). Set per edge by the
#: flow-gain estimator in its ``edges`` mode (:meth:`DesignModel.set_edge_gains`); a plant's
#: vector has none and ``r_terms`` then uses the law as written.
EDGE = len(ARRAY_FIELDS)
N_EDGES = 4
#: After the edge factors, the valve law the design model's flows use: 0 the ``gas`` law (ISO
#: 6358), 1 the ``paper`` law (``g sqrt(dp)``, Eqs. 4-9); at construction the model's own
#: (``params.model``). The flow-gain estimator's law selection may switch it
#: (:meth:`DesignModel.set_valve_law`); only the valve's flows read it (the chamber modulus and the
#: force balance stay the model's). A plant's vector has none and uses its own ``model``.
LAW = EDGE + N_EDGES
#: The valve laws, in the order of the :data:`LAW` entry.
VALVE_LAWS = ("gas", "paper")

#: Floor of R3 (m/s^3 per V): keeps u = -N/R3 finite if both chambers' flows vanish.
R3_MIN = 1.0
#: The supply pressure the model uses is at least this factor times the higher measured chamber
#: pressure. A chamber above the assumed supply proves the supply is higher (a regulator set above
#: the datasheet); a model that clipped the chamber to the assumed supply would believe it cannot be
#: filled (its fill edge's share of R3 zero) and divide by a far too small input gain. The factor
#: leaves the pressure drop that drives the flow into the chamber being filled. Measured
#: (docs/ROBUSTNESS.md): a 5 MPa supply under a 4 MPa model, case 1, 8.9x the nominal RMSE without
#: the floor, 1.1x with it.
SUPPLY_FLOOR = 1.05


@jit
def r_terms(P: np.ndarray, y: float, p1: float, p2: float) -> tuple:
    """(R1 1/s^2, R2 1/s, R3 for u >= 0, R3 for u < 0 in m/s^3/V) of Eq. (10) at (y, p1, p2).

    The supply pressure is the model's, raised to ``SUPPLY_FLOOR`` times the higher of ``p1, p2``
    when a measured chamber is above it; pressures are clipped to [exhaust, that supply]."""
    v1, v2 = chamber_volumes(y, P)
    a1 = P[_A1]
    a2 = P[_A2]
    m = P[_M]
    ps = max(P[_PS], SUPPLY_FLOOR * max(p1, p2))  # no chamber above the supply (SUPPLY_FLOOR)
    pr = P[_PR]
    p1c = min(max(p1, pr), ps)
    p2c = min(max(p2, pr), ps)
    if P[_MODULUS] == 0.0 or P[_MODEL] == 0.0:
        b1 = P[_KAPPA] * p1c
        b2 = P[_KAPPA] * p2c
    else:
        b1 = P[_BETA]
        b2 = P[_BETA]
    r1 = -(b1 * a1 * a1 / v1 + b2 * a2 * a2 / v2) / m
    r2 = -P[_B] / m
    law = P[LAW] if P.shape[0] > LAW else P[_MODEL]
    if law == 0.0:
        # volume flow per volt = (dqm/du) * R T / p, with dqm/du = qm(full open) / u_max
        k = P[_R] * P[_T] / P[_UMAX]
        c = P[_C]
        q11p = iso6358_flow(ps, p1c, c, P) * k / p1c  # fill 1
        q22p = iso6358_flow(p2c, pr, c, P) * k / p2c  # empty 2
        q11n = iso6358_flow(p1c, pr, c, P) * k / p1c  # empty 1
        q22n = iso6358_flow(ps, p2c, c, P) * k / p2c  # fill 2
    else:
        g = P[_G]
        delta = 1.0e-3 * ps
        q11p = g * sqrt_reg(ps - p1c, delta)
        q22p = g * sqrt_reg(p2c - pr, delta)
        q11n = g * sqrt_reg(p1c - pr, delta)
        q22n = g * sqrt_reg(ps - p2c, delta)
    if P.shape[0] > EDGE:  # the design model's per-edge factors (exactly 1.0 unless estimated)
        q11p *= P[EDGE]
        q22p *= P[EDGE + 1]
        q11n *= P[EDGE + 2]
        q22n *= P[EDGE + 3]
    r3p = (b1 * a1 / v1 * q11p + b2 * a2 / v2 * q22p) / m
    r3n = (b1 * a1 / v1 * q11n + b2 * a2 / v2 * q22n) / m
    return r1, r2, max(r3p, R3_MIN), max(r3n, R3_MIN)


@jit
def lumped_force(P: np.ndarray, p1: float, p2: float, velocity: float, acceleration: float) -> float:
    """F_L of Eq. (1) implied by pressures and motion: ``p1 A1 - p2 A2 - m a - b v``, N
    (minus the ambient force on the rod section in the ``gas`` model)."""
    f = p1 * P[_A1] - p2 * P[_A2] - P[_M] * acceleration - P[_B] * velocity
    if P[_MODEL] == 0.0:
        f -= P[_PA] * (P[_A1] - P[_A2])
    return f


def r1_lower_bound(params: PlantParams, *, stroke_fraction: float = 1.0) -> float:
    """Most negative R1 (1/s^2) over ``|y| <= stroke_fraction * L/2``: both chambers at supply
    pressure with the piston at the edge of that range (smallest volume on one side)."""
    a = params.to_array()
    ps = params.supply_pressure
    h = stroke_fraction * params.half_stroke
    return min(r_terms(a, y, ps, ps)[0] for y in (-h, 0.0, h))


@dataclass(frozen=True)
class DesignModel:
    """The controller's model of the plant (nominal parameters).

    :attr:`array` is the packed vector the compiled kernels read. Some of its entries may change
    after construction (``params`` keeps the design values): the supply pressure (a
    :class:`~pneumatic_control.core.supply.MeasuredSupply` writes the measured supply into it;
    the :class:`~pneumatic_control.core.stack.ControlStack` halves each do so on their own
    :meth:`copy`)
    and the valve's flow gain and the Coulomb friction (:meth:`set_flow_gain`,
    :meth:`set_coulomb_friction`, written each sample by
    :class:`~pneumatic_control.core.adaptation.FlowGainEstimator`)."""

    params: PlantParams

    @classmethod
    def from_plant(cls, params: PlantParams) -> "DesignModel":
        """The nominal model of a plant: the same parameters (and the same flow law)."""
        return cls(params=params)

    def __post_init__(self) -> None:
        own = float(VALVE_LAWS.index(self.params.model))
        object.__setattr__(self, "_array", np.concatenate([self.params.to_array(), np.ones(N_EDGES),
                                                           [own]]))

    def copy(self) -> "DesignModel":
        """An independent model with the same parameters and the same packed vector (measured
        supply, flow-gain and edge factors as they are now): what each half of a
        :class:`~pneumatic_control.core.stack.ControlStack` owns, so nothing written into one
        model's vector reaches another by accident."""
        twin = DesignModel(self.params)
        twin.array[:] = self.array
        return twin

    @property
    def array(self) -> np.ndarray:
        """Packed parameter vector for the compiled kernels."""
        return self._array  # type: ignore[attr-defined]

    @property
    def flow_gain(self) -> float:
        """The flow-gain factor in use on the valve law in use: the packed conductance over the
        design value (``gas`` law) or the packed ``g`` over the design value (``paper`` law); 1 =
        the design model's valve."""
        if self.array[LAW] == 0.0:
            return float(self.array[_C] / self.params.sonic_conductance)
        return float(self.array[_G] / self.params.paper_flow_gain)

    @property
    def valve_law(self) -> str:
        """The valve law in use (:data:`VALVE_LAWS`; the model's own unless the flow-gain
        estimator's law selection switched it)."""
        return VALVE_LAWS[int(self.array[LAW])]

    def set_valve_law(self, law: str) -> None:
        """Use the valve law ``law`` (:data:`VALVE_LAWS`) for the model's flows from now on."""
        if law not in VALVE_LAWS:
            raise ValueError(f"valve law must be one of {list(VALVE_LAWS)}, got {law!r}")
        self.array[LAW] = float(VALVE_LAWS.index(law))

    def set_flow_gain(self, theta: float) -> None:
        """Scale the model's valve by ``theta`` (> 0): the sonic conductance (``gas`` law) and the
        ``paper`` law's gain ``g``, so every mass-flow term and ``R3`` scale by ``theta``."""
        theta = float(theta)
        if not (math.isfinite(theta) and theta > 0.0):
            raise ValueError(f"flow-gain factor must be finite and > 0, got {theta}")
        self.array[_C] = self.params.sonic_conductance * theta
        self.array[_G] = self.params.paper_flow_gain * theta

    @property
    def coulomb_friction(self) -> float:
        """The Coulomb friction in use, N (the friction feedforward's magnitude; the design value
        unless :class:`~pneumatic_control.core.adaptation.FlowGainEstimator` estimates it)."""
        return float(self.array[_FC])

    def set_coulomb_friction(self, value: float) -> None:
        """Set the Coulomb friction in use (finite, >= 0 N)."""
        value = float(value)
        if not (math.isfinite(value) and value >= 0.0):
            raise ValueError(f"Coulomb friction must be finite and >= 0 N, got {value}")
        self.array[_FC] = value

    @property
    def edge_gains(self) -> tuple[float, ...]:
        """The four per-edge factors in use (see :data:`EDGE`)."""
        return tuple(float(v) for v in self.array[EDGE:EDGE + N_EDGES])

    def set_edge_gains(self, gains) -> None:
        """Set the four per-edge factors (each finite and > 0; order: see :data:`EDGE`)."""
        g = [float(v) for v in gains]
        if len(g) != N_EDGES or not all(math.isfinite(v) and v > 0.0 for v in g):
            raise ValueError(f"edge gains must be {N_EDGES} finite factors > 0, got {gains}")
        self.array[EDGE:EDGE + N_EDGES] = g

    @property
    def u_max(self) -> float:
        return self.params.u_max

    def r_terms(self, y: float, p1: float, p2: float) -> tuple[float, float, float, float]:
        """(R1, R2, R3+, R3-) of Eq. (10); see :func:`r_terms`."""
        return r_terms(self.array, float(y), float(p1), float(p2))
