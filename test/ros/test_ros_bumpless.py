"""Bumpless restart (issue 7 point 5, the joint test of the controller and the plant): for the
BSMC and the PID, the controller is stopped for 1 s (SIGSTOP / SIGCONT) or killed and started
again mid-run (through the harness's ``during`` handle), or the plant is emergency-stopped and
reset 1 s later (the controller runs on meanwhile: it holds the piston while the valve reports
0 V, core/resume.py ValveHold); from resume on the valve command steps
by at most 2 V (the plant's resume slew limit and the controller's resume; the valve's own step to
0 V when its watchdog trips is the safe state, not a resume), no end stop is hit, and the tracking
error is back within 1 s of resume (the first sample the valve applies a voltage again): within 1 mm
of the controller's own nominal error over the same samples (offline, same seed; up to 3.4 mm for
the PID, and 2.3 mm for the BSMC when the window holds the reversal at 5.1 s), within 2 mm for a
PID killed and restarted (its integrator starts from zero: harness/outage.py).
The controller re-enters on a reference blended from the measured position
(core/resume.py): without it the PID caught up the 130-190 mm the reference had moved at -10 V
and overshot into the -250 mm end stop."""
from __future__ import annotations

import pytest

from pneumatic_control.core.scenarios import get_scenario
from pneumatic_control.harness import run_graph
from pneumatic_control.harness.outage import Outage, error_margin, resume_of
from graph_checks import command_error
from rostest_helpers import child_env

pytestmark = [pytest.mark.ros, pytest.mark.slow]

#: s of plant time per run. A controller killed at 2 s and started again 1 s later applied a
#: voltage again 2.55-3.25 s after the kill here (4 runs forked from the warm parent, 2026-12-13;
#: 1.8-7 s as a fresh interpreter: its start, then Fast DDS's up to 3 s until the graph's older
#: participants announce themselves to the new one, docs/ROS.md "Start-up"); then it needs 1.5 s
#: of checked tracking, so 12 s leaves more than 5 s for a late restart
DURATION = {"stop": 6.0, "kill": 12.0, "estop": 6.0}


@pytest.mark.parametrize("controller", ["bsmc", "pid"])
@pytest.mark.parametrize("kind", ["stop", "kill", "estop"])
def test_resume_after_an_outage_is_bumpless(domain_id, controller, kind, tmp_path):
    outage = Outage(kind, at_s=2.0, length_s=1.0)
    res = run_graph("1", controller, duration=DURATION[kind], seed=1, env=child_env(domain_id), log_dir=tmp_path,
                    grace=5.0, during=outage)
    assert outage.at is not None and (kind == "kill" or outage.cont is not None)
    if kind == "estop":  # latched, then released by the reset
        assert [ok for ok, _ in outage.answers] == [True, True], outage.answers
    # resume = the first sample at which the valve applies a voltage again after its 0 V (raises
    # if it never went safe or never came back)
    r = resume_of(res, outage, case="1", controller=controller, duration=DURATION[kind], seed=1)
    # no end stop: the piston stays inside the stroke with a margin of 5 mm
    assert r.max_abs_position < get_scenario("1").plant.stroke / 2 - 0.005, r
    # from resume on (the valve's own step into its safe state is not one), the held voltage
    # steps by at most 2 V per sample
    assert r.max_step <= 2.0 + 1e-9, r
    # 1-1.5 s after the resume: within 1 mm of the controller's own nominal error over the same
    # samples (offline, same seed); 2 mm for a restarted PID, whose integrator starts from zero
    # (harness/outage.py error_margin)
    assert r.samples_checked > 50, r
    assert r.error < r.nominal_error + error_margin(kind, controller), r
    # and every command was the law on its inputs, re-entry included (graph_checks models the
    # resume, the valve hold and the blend as controller_node does; a missing blend or hold is
    # volts off). Not for a restarted PID: its new process starts with a zero integrator, which
    # the checker cannot see. 1e-6 V, not graph_checks' 1e-9: where two references the PID could
    # have held give the same command, the checker follows one of them, and its state drifts
    # from the node's by up to 4.5e-9 V over the run (measured)
    if not (kind == "kill" and controller == "pid"):
        assert command_error(res) <= 1e-6
