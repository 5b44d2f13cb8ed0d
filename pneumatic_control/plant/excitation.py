"""A scenario's closed loop over any plant of the contract, recorded for identification.

:func:`run_excitation` runs a scenario (by default case ``ident``: moves to +-200 mm and a chirp
under the conservative PID of its preset) against a
:class:`~pneumatic_control.plant.contract.PlantInterface` — a device driver
(:mod:`pneumatic_control.plant.modbus`), the simulated plant, a user's own — one
``step(u, dt)`` per sample, the PID on the sample it returns, exactly as the offline simulator
orders them (``u_k`` from the reference and measurement of sample ``k``, held over
``[t_k, t_k+1)``). It returns the record as :class:`~pneumatic_control.core.identify.IdentData`
(SI units), what :func:`~pneumatic_control.core.identify.identify` fits.

Pacing is the caller's: ``pace(k)`` is called before each step (a bench's sample clock; the
lockstep twin needs none).
"""
from __future__ import annotations

from typing import Any, Callable

import numpy as np

from pneumatic_control.core.controllers import make_controller
from pneumatic_control.core.identify import IdentData
from pneumatic_control.core.model import DesignModel
from pneumatic_control.core.scenarios import Scenario, get_scenario


def run_excitation(plant: Any, scenario: Scenario | str = "ident", *,
                   pace: Callable[[int], None] | None = None) -> IdentData:
    """Run ``scenario``'s reference under its controller (the PID) on ``plant``; the record.

    Args:
        plant: any object with ``reset()`` and ``step(u, dt)`` (the plant contract).
        scenario: a :class:`Scenario` or its name (its reference, duration, sample time ``dt``
            in s, controller preset).
        pace: called with the sample index before each step (None: as fast as the plant answers).

    Raises:
        ValueError: the scenario's controller is not the PID (the BSMC needs an observer).
        PlantIOError: from the plant, as it raised it.
    """
    sc = get_scenario(scenario) if isinstance(scenario, str) else scenario
    if sc.controller != "pid":
        raise ValueError(f"run_excitation runs the PID of an identification case; {sc.name} uses {sc.controller}")
    ctrl = make_controller("pid", model=DesignModel(sc.plant), preset=sc.controller_preset)
    n, dt = sc.n_samples, sc.dt
    rec = np.zeros((4, n))
    meas = plant.reset()
    for k in range(n):
        u = ctrl.step(sc.reference.sample(k * dt), meas, None, dt).voltage
        rec[:, k] = meas.position, meas.pressure_1, meas.pressure_2, u
        if pace is not None:
            pace(k)
        meas = plant.step(u, dt)
    return IdentData(dt, rec[0], rec[1], rec[2], rec[3])
