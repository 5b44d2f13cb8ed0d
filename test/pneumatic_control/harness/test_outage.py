"""harness/outage.py: the Outage callback's arguments and the calls it makes on a run handle."""
from __future__ import annotations

import math
import signal

import pytest

from pneumatic_control.harness.outage import OUTAGE_KINDS, Outage


@pytest.mark.parametrize("kind, at_s, length_s, match", [
    ("pause", 2.0, 1.0, "kind must be one of stop, kill, estop, got 'pause'"),
    ("", 2.0, 1.0, "kind must be one of"),
    (None, 2.0, 1.0, "kind must be one of"),
    ("stop", math.nan, 1.0, "at_s must be a finite number of s > 0, got nan"),
    ("stop", math.inf, 1.0, "at_s must be a finite number"),
    ("stop", 0.0, 1.0, "at_s must be a finite number"),
    ("stop", -1.0, 1.0, "at_s must be a finite number"),
    ("stop", "2", 1.0, "at_s must be a finite number of s > 0, got '2'"),
    ("stop", True, 1.0, "at_s must be a finite number"),
    ("kill", 2.0, 0.0, "length_s must be a finite number"),
    ("estop", 2.0, -math.inf, "length_s must be a finite number"),
    ("estop", 2.0, None, "length_s must be a finite number of s > 0, got None"),
])
def test_bad_arguments_are_refused(kind, at_s, length_s, match):
    with pytest.raises(ValueError, match=match):
        Outage(kind, at_s=at_s, length_s=length_s)


class _Handle:
    """The part of RunHandle an Outage uses, recording the calls."""

    rate_hz = 200.0

    def __init__(self) -> None:
        self.samples, self.calls = 0, []

    def signal(self, name, sig):
        self.calls.append((self.samples, "signal", name, sig))

    def restart(self, name):
        self.calls.append((self.samples, "restart", name))

    def trigger(self, node, service):
        self.calls.append((self.samples, "trigger", node, service))
        return True, "ok"


@pytest.mark.parametrize("kind, expected", [
    ("stop", [(400, "signal", "controller_node", signal.SIGSTOP), (600, "signal", "controller_node", signal.SIGCONT)]),
    ("kill", [(400, "signal", "controller_node", signal.SIGKILL), (400, "restart", "controller_node")]),
    ("estop", [(400, "trigger", "plant_node", "emergency_stop"), (600, "trigger", "plant_node", "reset")]),
])
def test_each_kind_acts_once_at_its_samples(kind, expected):
    assert kind in OUTAGE_KINDS
    outage, h = Outage(kind, at_s=2.0, length_s=1.0), _Handle()
    for k in range(0, 1200, 4):  # the harness calls it about every 50 ms, with the count so far
        h.samples = k
        outage(h)
    assert h.calls == expected
    assert outage.at == 400 and outage.cont == (None if kind == "kill" else 600)
    assert outage.answers == ([(True, "ok")] * 2 if kind == "estop" else [])


@pytest.mark.parametrize("kind, controller, margin", [
    ("stop", "bsmc", 0.001), ("stop", "pid", 0.001), ("kill", "bsmc", 0.001), ("kill", "pid", 0.002),
    ("estop", "bsmc", 0.001), ("estop", "pid", 0.001),
])
def test_error_margin_is_1_mm_but_2_mm_for_a_restarted_pid(kind, controller, margin):
    from pneumatic_control.harness.outage import error_margin
    assert error_margin(kind, controller) == margin
