"""Plant parameters: one frozen dataclass, SI units, with the paper's presets.

Values the paper gives are cited (Table 1 = simulation model, Table 4 = test bench); every value it
does not give is marked ``ASSUMPTION`` where it is defined, with the reason for the number.

Geometry convention: ``y`` is the piston position, 0 at mid-stroke, positive on extension, limited to
``[-stroke/2, +stroke/2]``. Chamber 1 (cap side, area ``A1``) grows with ``y``; chamber 2 (rod side,
area ``A2 = A1 - A_rod``) shrinks. Pressures are absolute.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields, replace
from typing import Any

import numpy as np

from pneumatic_sim.errors import PlantError

#: Plant models: ``gas`` (ISO 6358 mass flow, polytropic chambers; default) or ``paper``
#: (Eqs. 1-9: volumetric turbulent-orifice flow and a bulk modulus).
PLANT_MODELS = ("gas", "paper")
#: Bulk modulus in the ``paper`` model: ``kappa*p`` per chamber, or the constant ``beta_e``.
MODULUS_MODES = ("kappa_p", "constant")

P_ATM = 101_325.0  #: ambient pressure, Pa
RHO_ANR = 1.185  #: air density at ISO 8778 standard reference atmosphere (20 C, 1 bar), kg/m^3
T_ANR = 293.15  #: ISO 8778 reference temperature, K


@dataclass(frozen=True)
class PlantParams:
    """All parameters of the simulated cylinder, valve, sensors and environment (SI units)."""

    # --- model choice -----------------------------------------------------------------------
    model: str = "gas"  #: ``gas`` or ``paper`` (see :data:`PLANT_MODELS`)
    modulus: str = "kappa_p"  #: ``paper`` model only: ``kappa_p`` or ``constant``
    # --- cylinder (Table 1) ---------------------------------------------------------------
    piston_diameter: float = 0.040  #: D, m (Table 1)
    rod_diameter: float = 0.025  #: d, m (Table 1)
    stroke: float = 0.500  #: m (Table 4: 0-500 mm)
    #: dead volume of each chamber at its end of stroke (ports, hoses to the valve), m^3.
    #: ASSUMPTION: 2e-5 m^3 = 20 cm^3 (a short 6 mm hose plus port); the paper gives none.
    dead_volume_1: float = 2.0e-5
    dead_volume_2: float = 2.0e-5
    mass: float = 2.2  #: moving mass m, kg (Table 1; Table 4 bench: 1.6 kg)
    viscous_friction: float = 50.0  #: b_p, N s/m (Table 1, printed "Nm s^-1")
    #: Coulomb friction level, N. ASSUMPTION for the bench (40 mm seals at up to 4 MPa); the
    #: paper's simulation uses 1000 N (S_f = -(2000/pi) atan(1000 v), bounded by 1000 N).
    coulomb_friction: float = 40.0
    #: static (breakaway) friction, N; Stribeck curve from static to Coulomb. ASSUMPTION: 1.2x Coulomb.
    static_friction: float = 48.0
    #: Stribeck velocity, m/s. ASSUMPTION (typical seal value, 5-50 mm/s). With 1.2x and 20 mm/s the
    #: curve's negative slope stays below 300 N s/m, so stick-slip does not make trajectories chaotic.
    stribeck_velocity: float = 0.02
    #: below this speed the piston can stick (Karnopp stick band), m/s. ASSUMPTION (numerical).
    stick_velocity: float = 1.0e-4
    # --- gas (Table 1) --------------------------------------------------------------------
    gas_constant: float = 287.0  #: R_c, J/(kg K) (Table 1)
    temperature: float = 293.0  #: T_d, K (Table 1); supply and chamber gas temperature
    kappa: float = 1.4  #: adiabatic coefficient (Table 1); also the polytropic index of the chambers
    #: constant bulk modulus for ``modulus == "constant"``, Pa. ASSUMPTION: kappa * 2 MPa.
    beta_e: float = 2.8e6
    # --- pressures ------------------------------------------------------------------------
    supply_pressure: float = 4.0e6 + P_ATM  #: p_s absolute, Pa (Sec. 4.4: 4 MPa gauge)
    exhaust_pressure: float = P_ATM  #: p_r absolute, Pa (valve exhaust to atmosphere)
    ambient_pressure: float = P_ATM  #: acts on the rod's cross-section, Pa
    # --- valve (Table 4: 80 Hz natural frequency) -------------------------------------------
    u_max: float = 10.0  #: input range +-u_max, V
    valve_natural_frequency: float = 80.0  #: Hz (Table 4)
    valve_damping: float = 0.7  #: spool damping ratio. ASSUMPTION (typical servo-valve value).
    #: sonic conductance of each metering edge at full opening, m^3/(s Pa) (ISO 6358).
    #: ASSUMPTION: 2e-8 = 2.0 dm^3/(s bar), a high-flow 1/8" proportional valve, sized so that case
    #: 3's steps (peak 1.1 m/s) stay within the valve's flow at 4 MPa.
    sonic_conductance: float = 2.0e-8
    critical_pressure_ratio: float = 0.3  #: b of ISO 6358. ASSUMPTION (typical 0.2-0.5).
    #: pressure ratio above which the subsonic flow law is linearised (laminar end), 1.
    #: ASSUMPTION (numerical: removes the infinite slope of sqrt(1 - r) at r -> 1).
    laminar_pressure_ratio: float = 0.999
    #: leakage conductance of each edge at the closed (centre) position, fraction of full. ASSUMPTION.
    leakage_fraction: float = 0.002
    dead_zone: float = 0.0  #: valve dead zone, V (optional; 0 = none)
    #: internal (cross-piston) leakage coefficient C_i of Eqs. (2)-(3), m^3/(s Pa) (``paper`` model).
    internal_leakage: float = 0.0
    #: ``paper`` model valve gain g = sqrt(2) k_q k_i, m^3/(s V sqrt(Pa)) (Eqs. 4-9).
    #: ASSUMPTION: about the ``gas`` model's volume flow at 10 V into 2 MPa from a 4 MPa supply.
    paper_flow_gain: float = 2.6e-7
    # --- load and disturbance ---------------------------------------------------------------
    load_force: float = 0.0  #: constant external force opposing extension, N
    disturbance_amplitude: float = 0.0  #: sinusoidal force amplitude, N (Sec. 4.1: 500 N)
    disturbance_frequency: float = 2.0  #: Hz (Sec. 4.1: 500 sin(4 pi t) N -> 2 Hz)
    #: step added to the load from ``load_step_time`` on, N (a payload picked up; 0 = none).
    load_step_force: float = 0.0
    load_step_time: float = 0.0  #: s, when ``load_step_force`` starts to act
    # --- sensors ----------------------------------------------------------------------------
    encoder_lines_per_m: float = 200.0 / 0.0254  #: 200 lines per inch (Sec. 4.3)
    encoder_quadrature: bool = False  #: x4 decoding: 0.03175 mm per count instead of 0.127 mm
    pressure_noise_std: float = 2.0e3  #: pressure sensor noise, Pa (1 sigma). ASSUMPTION (0.05 % FS).
    # --- initial condition ----------------------------------------------------------------
    initial_position: float = 0.0  #: m (Sec. 4.1: piston starts mid-stroke)

    # ------------------------------------------------------------------------------------
    def __post_init__(self) -> None:
        if self.model not in PLANT_MODELS:
            raise PlantError(f"unknown plant model {self.model!r}; choose one of {list(PLANT_MODELS)}")
        if self.modulus not in MODULUS_MODES:
            raise PlantError(f"unknown modulus mode {self.modulus!r}; choose one of {list(MODULUS_MODES)}")
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, float) and not math.isfinite(v):
                raise PlantError(f"plant parameter {f.name} must be finite, got {v}")
        positive = ("piston_diameter", "stroke", "dead_volume_1", "dead_volume_2", "mass",
                    "gas_constant", "temperature", "kappa", "beta_e", "supply_pressure",
                    "exhaust_pressure", "u_max", "valve_natural_frequency", "valve_damping",
                    "sonic_conductance", "paper_flow_gain", "encoder_lines_per_m",
                    "stribeck_velocity", "stick_velocity")
        for name in positive:
            if getattr(self, name) <= 0.0:
                raise PlantError(f"plant parameter {name} must be > 0, got {getattr(self, name)}")
        nonneg = ("rod_diameter", "viscous_friction", "coulomb_friction", "static_friction",
                  "leakage_fraction", "dead_zone", "internal_leakage", "pressure_noise_std", "disturbance_frequency",
                  "load_step_time")
        for name in nonneg:
            if getattr(self, name) < 0.0:
                raise PlantError(f"plant parameter {name} must be >= 0, got {getattr(self, name)}")
        if self.rod_diameter >= self.piston_diameter:
            raise PlantError("rod_diameter must be smaller than piston_diameter")
        if self.supply_pressure <= self.exhaust_pressure:
            raise PlantError("supply_pressure must exceed exhaust_pressure")
        if not 0.0 < self.critical_pressure_ratio < self.laminar_pressure_ratio < 1.0:
            raise PlantError("need 0 < critical_pressure_ratio < laminar_pressure_ratio < 1")
        if abs(self.initial_position) > self.stroke / 2:
            raise PlantError(f"initial_position {self.initial_position} m is outside the stroke "
                             f"+-{self.stroke / 2} m")
        if self.dead_zone >= self.u_max:
            raise PlantError("dead_zone must be smaller than u_max")

    # --- derived quantities -----------------------------------------------------------------
    @property
    def area_1(self) -> float:
        """Cap-side piston area A1, m^2."""
        return math.pi * self.piston_diameter**2 / 4.0

    @property
    def area_2(self) -> float:
        """Rod-side annulus area A2, m^2."""
        return math.pi * (self.piston_diameter**2 - self.rod_diameter**2) / 4.0

    @property
    def half_stroke(self) -> float:
        return self.stroke / 2.0

    @property
    def v01(self) -> float:
        """Chamber-1 volume at y = 0 (mid-stroke), m^3: V01 of Eq. (2)."""
        return self.dead_volume_1 + self.area_1 * self.half_stroke

    @property
    def v02(self) -> float:
        """Chamber-2 volume at y = 0 (mid-stroke), m^3: V02 of Eq. (3)."""
        return self.dead_volume_2 + self.area_2 * self.half_stroke

    @property
    def flow_coefficient(self) -> float:
        """rho_0 sqrt(T_0 / T) of the ISO 6358 flow law, kg/m^3."""
        return RHO_ANR * math.sqrt(T_ANR / self.temperature)

    @property
    def encoder_resolution(self) -> float:
        """Position quantum of the encoder, m (0.127 mm, or 0.03175 mm with x4 decoding)."""
        return 1.0 / (self.encoder_lines_per_m * (4.0 if self.encoder_quadrature else 1.0))

    def replace(self, **changes: Any) -> "PlantParams":
        """A copy with some fields changed (validated)."""
        unknown = set(changes) - {f.name for f in fields(self)}
        if unknown:
            raise PlantError(f"unknown plant parameter(s): {sorted(unknown)}")
        return replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    def to_array(self) -> np.ndarray:
        """Packed float64 vector for the compiled kernels (layout: :data:`ARRAY_FIELDS`)."""
        return np.array([_as_float(self, name) for name in ARRAY_FIELDS], dtype=np.float64)


def _as_float(p: PlantParams, name: str) -> float:
    if name == "model":
        return float(PLANT_MODELS.index(p.model))
    if name == "modulus":
        return float(MODULUS_MODES.index(p.modulus))
    if name.startswith("_"):
        return float(getattr(p, name[1:]))
    return float(getattr(p, name))


#: Field order of :meth:`PlantParams.to_array`: every dataclass field, then derived values
#: (prefixed ``_``) that the kernels need.
ARRAY_FIELDS: tuple[str, ...] = tuple(f.name for f in fields(PlantParams)) + (
    "_area_1", "_area_2", "_half_stroke", "_v01", "_v02", "_encoder_resolution", "_flow_coefficient")
#: Index of each name in the packed vector (the kernels use these as compile-time constants).
IDX: dict[str, int] = {name: i for i, name in enumerate(ARRAY_FIELDS)}

PLANT_PRESETS: dict[str, PlantParams] = {
    # Table 1 (co-simulation model) with Sec. 4.1's friction S_f = -(2000/pi) atan(1000 v):
    # a regularised Coulomb law of level 1000 N (realised with a Karnopp stick band, see dynamics).
    "paper-sim": PlantParams(
        mass=2.2, viscous_friction=50.0, piston_diameter=0.040, rod_diameter=0.025,
        coulomb_friction=1000.0, static_friction=1000.0),
    # Table 4 (test bench): 1.6 kg, area ratio 1:2.5 (A2 = A1 / 2.5), 80 Hz valve, 500 mm stroke.
    # ASSUMPTION: piston diameter 40 mm as in Table 1 (Table 4 gives only the ratio), so the rod is
    # sqrt(D^2 (1 - 1/2.5)) = 31.0 mm.
    "paper-experiment": PlantParams(
        mass=1.6, piston_diameter=0.040, rod_diameter=0.040 * math.sqrt(1.0 - 1.0 / 2.5)),
}


def plant_preset(name: str) -> PlantParams:
    """Look a preset up by name (``paper-sim`` or ``paper-experiment``)."""
    try:
        return PLANT_PRESETS[name]
    except KeyError:
        raise PlantError(f"unknown plant preset {name!r}; choose one of {sorted(PLANT_PRESETS)}") from None
