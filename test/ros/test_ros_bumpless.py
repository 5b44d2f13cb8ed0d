"""Bumpless restart (issue 7 point 5, the joint test of the controller and the plant): for the
BSMC and the PID, the controller is stopped for 1 s (SIGSTOP / SIGCONT) or killed and started
again mid-run (through the harness's ``during`` handle); from resume on the valve command steps
by at most 2 V (the plant's resume slew limit and the controller's resume; the valve's own step to
0 V when its watchdog trips is the safe state, not a resume), no end stop is hit, and the tracking
error is back within 1 s of resume: under 1 mm for the BSMC; for the PID, whose own nominal error
in that window is up to 3.4 mm (offline, same seed), under that nominal maximum plus 1 mm.
The controller re-enters on a reference blended from the measured position
(core/resume.py): without it the PID caught up the 130-190 mm the reference had moved at -10 V
and overshot into the -250 mm end stop."""
from __future__ import annotations

import signal

import numpy as np
import pytest

from pneumatic_control.core.scenarios import get_scenario
from pneumatic_control.core.simulate import simulate
from pneumatic_control.harness import run_graph
from rostest_helpers import child_env

pytestmark = [pytest.mark.ros, pytest.mark.slow]

OUTAGE_AT, OUTAGE_S = 2.0, 1.0
#: s of plant time per run: a controller restarted at once after a SIGKILL got its first input
#: 6-7 s after the kill here (Fast DDS: the same delay after a 3 s wait before the restart, so it
#: is the killed participant's, not the start-up's), then it needs 1.5 s of checked tracking
DURATION = {"stop": 8.0, "kill": 16.0}


class Outage:
    """The ``during`` callback of the run: at sample OUTAGE_AT * 200 (as the harness counts the
    measurements) SIGSTOP the controller for OUTAGE_S of plant time, or SIGKILL it and start it
    again with the same command line at once (as a supervisor would)."""

    def __init__(self, kind: str) -> None:
        self.kind = kind
        self.at: int | None = None  #: measurements received when the controller went down
        self.cont: int | None = None

    def __call__(self, h) -> None:
        start, end = int(OUTAGE_AT * h.rate_hz), int((OUTAGE_AT + OUTAGE_S) * h.rate_hz)
        if self.at is None and h.samples >= start:
            self.at = h.samples
            if self.kind == "stop":
                h.signal("controller_node", signal.SIGSTOP)
            else:
                h.signal("controller_node", signal.SIGKILL)
                h.restart("controller_node")
        elif self.kind == "stop" and self.at is not None and self.cont is None and h.samples >= end:
            self.cont = h.samples
            h.signal("controller_node", signal.SIGCONT)


@pytest.mark.parametrize("controller", ["bsmc", "pid"])
@pytest.mark.parametrize("kind", ["stop", "kill"])
def test_resume_after_an_outage_is_bumpless(domain_id, controller, kind, tmp_path):
    outage = Outage(kind)
    res = run_graph("1", controller, duration=DURATION[kind], seed=1, env=child_env(domain_id), log_dir=tmp_path,
                    grace=5.0, during=outage)
    assert outage.at is not None and (kind == "kill" or outage.cont is not None)
    meas = sorted(res.samples["measurement"])
    t = np.array([s for s, _ in meas])
    applied = np.array([m.applied_voltage for _, m in meas])
    pos = np.array([m.position for _, m in meas])
    sc = get_scenario("1")
    # no end stop: the piston stays inside the stroke with a margin of 5 mm
    assert np.max(np.abs(pos)) < sc.plant.stroke / 2 - 0.005, np.max(np.abs(pos))
    # the valve went safe during the outage; resume = the first sample answered after it
    outage_start = t[outage.at - 1]
    cmds = np.array(sorted(s for s, _ in res.samples["valve_command"]))
    resume = cmds[cmds > outage_start + int(0.5 * OUTAGE_S * 1e9)][0]
    assert np.any(applied[(t > outage_start) & (t <= resume)] == 0.0)
    # from resume on (the valve's own step into its safe state is not one), the held voltage
    # steps by at most 2 V per sample
    after = (t >= resume) & (t < resume + int(3.0 * 1e9))
    steps = np.abs(np.diff(applied[after]))
    assert steps.max() <= 2.0 + 1e-9, steps.max()
    # back under 1 mm within 1 s of resume
    a = res.arrays
    late = (a["stamp_ns"] >= resume + int(1e9)) & (a["stamp_ns"] <= resume + int(1.5e9))
    assert late.sum() > 50
    err = np.abs(a["position"][late] - a["reference"][late])
    if controller == "bsmc":
        assert err.max() < 0.001, err.max()
    else:  # the PID's own nominal error over the same samples (offline, same seed), plus 1 mm
        off = simulate(sc, controller, seed=1, duration=DURATION[kind])
        k = (a["stamp_ns"][late] - t[0]) // int(round(sc.dt * 1e9))
        nominal = np.abs(off["position"][k] - off["ref_position"][k])
        assert err.max() < nominal.max() + 0.001, (err.max(), nominal.max())
