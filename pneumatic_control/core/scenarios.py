"""Named scenarios: the paper's simulation case and the four experimental cases (Sec. 4.4).

A scenario fixes the plant (preset, supply pressure, load, disturbance), the reference, the
duration and the sample time. Supply pressures are the paper's gauge values plus 1 atm (the plant
works in absolute pressure).
"""
from __future__ import annotations

from dataclasses import dataclass, replace

from pneumatic_control.core import trajectories as tr
from pneumatic_control.errors import UsageError
from pneumatic_sim.params import P_ATM, PlantParams, plant_preset

DT = 0.005  #: sample time, s (dSPACE DS1104 at 0.2 kHz)


@dataclass(frozen=True)
class Scenario:
    name: str
    title: str
    plant: PlantParams
    reference: tr.Trajectory
    duration: float  #: s
    dt: float = DT  #: s
    #: gain preset used when none is given (the presets are tuned per plant; see controllers).
    controller_preset: str = "200hz"
    #: the paper's own gains for this plant (Table 2 for the simulation, Table 5 for the bench).
    paper_preset: str = "paper-experiment"
    #: controller used when none is given (``bsmc``; the identification run: ``pid``).
    controller: str = "bsmc"

    def with_duration(self, duration: float) -> "Scenario":
        if not (duration > 0.0 and duration < 1e6):
            raise UsageError(f"duration must be > 0 s, got {duration}")
        return replace(self, duration=float(duration))

    @property
    def n_samples(self) -> int:
        return int(round(self.duration / self.dt))


def _bench(gauge_mpa: float, load: float) -> PlantParams:
    return plant_preset("paper-experiment").replace(supply_pressure=gauge_mpa * 1e6 + P_ATM, load_force=load)


SCENARIOS: dict[str, Scenario] = {
    "sim": Scenario(
        "sim", "Sec. 4.1 simulation: 0.2 sin(2t)(1-exp(-0.01t^3)) m, 1000 N Coulomb, 500 N at 2 Hz, 4 MPa",
        plant_preset("paper-sim").replace(supply_pressure=4.0e6 + P_ATM, disturbance_amplitude=500.0,
                                          disturbance_frequency=2.0),
        tr.paper_sim(0.2, 2.0, 0.01), 20.0, controller_preset="200hz-sim", paper_preset="paper-sim"),
    "1": Scenario("1", "Case 1: 200 mm sine at 0.25 Hz, 40 N load, 4 MPa",
                  _bench(4.0, 40.0), tr.sine(0.2, 0.25, 1.0), 20.0),
    # ASSUMPTION: the paper states the 40 N load only for cases 1 and 4.
    "2": Scenario("2", "Case 2: two ramps at 20 mm/s, 4 MPa",
                  _bench(4.0, 0.0), tr.ramps((0.5, 10.5, 20.5), (0.02, -0.02, 0.0), 1.0), 22.0),
    "3": Scenario("3", "Case 3: 200 mm steps at 0.25 Hz, 4 MPa",
                  _bench(4.0, 0.0), tr.steps(0.0, 0.2, 0.25, 0.4, 0.5), 20.0),
    "4": Scenario("4", "Case 4: as case 1 at 3 MPa",
                  _bench(3.0, 40.0), tr.sine(0.2, 0.25, 1.0), 20.0),
    # Commissioning: the excitation `pneumatic identify` fits the design model to (no load; the
    # bench plant at 4 MPa is only the nominal guess, the run is meant for the unknown cylinder).
    "ident": Scenario("ident", "Identification: moves to +-200 mm, then a 30 mm chirp 0.3-4 Hz, "
                               "conservative P controller, 4 MPa",
                      _bench(4.0, 0.0), tr.ident(), 28.0, controller_preset="ident", controller="pid"),
}
SCENARIO_NAMES = tuple(SCENARIOS)
EXPERIMENT_CASES = ("1", "2", "3", "4")


def get_scenario(name: str) -> Scenario:
    """Look a scenario up: ``sim``, ``1``..``4`` or ``ident`` (``case1`` etc. also accepted)."""
    key = str(name).lower().removeprefix("case").removeprefix("_")
    try:
        return SCENARIOS[key]
    except KeyError:
        raise UsageError(f"unknown case {name!r}; choose one of {list(SCENARIO_NAMES)}") from None
