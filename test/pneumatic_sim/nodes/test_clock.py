"""The lockstep plant's clock rule (pneumatic_sim.nodes.clock): pure, wall-clock times given."""
from __future__ import annotations

import pytest

from pneumatic_sim.nodes.clock import LockstepGate, sim_time_refusal

MS = 1_000_000  # ns


def test_next_sample_goes_once_its_command_is_in():
    g = LockstepGate(timeout=0.1, period=0.005)
    g.published(0, 0)
    assert not g.answered(1)  # a command for another sample does not release it
    assert g.answered(0)
    assert not g.answered(0)  # once
    assert g.timeouts == 0 and g.answering


@pytest.mark.parametrize("now_ms, expired", [(99, False), (100, True), (250, True)])
def test_timeout_is_counted_and_then_real_time_pace(now_ms, expired):
    g = LockstepGate(timeout=0.1, period=0.005)
    g.published(7, 0)
    assert g.overdue(now_ms * MS) is expired
    assert g.expired(now_ms * MS) is expired
    assert g.timeouts == int(expired) and g.answering is not expired
    if expired:  # no longer answering: the next sample waits one period only
        g.published(8, 300 * MS)
        assert not g.expired(304 * MS) and g.expired(305 * MS)
        assert g.timeouts == 2
        g.published(9, 310 * MS)
        assert not g.answered(5) and g.answering  # an old command: alive, full timeout again
        assert not g.expired(400 * MS) and g.expired(410 * MS)
        g.published(10, 420 * MS)
        assert not g.answering and g.answered(10) and g.answering  # the newest: lockstep again


def test_not_waiting_never_expires():
    g = LockstepGate(timeout=0.1, period=0.005)
    assert not g.overdue(10**12) and not g.expired(10**12) and g.timeouts == 0


@pytest.mark.parametrize("kwargs, match", [
    ({"timeout": 0.0, "period": 0.005}, "timeout must be finite and > 0"),
    ({"timeout": float("nan"), "period": 0.005}, "timeout must be finite and > 0"),
    ({"timeout": 1.0, "period": -1.0}, "period must be finite and > 0"),
])
def test_bad_settings(kwargs, match):
    with pytest.raises(ValueError, match=match):
        LockstepGate(**kwargs)


@pytest.mark.parametrize("name, value, refused", [
    ("use_sim_time", True, True), ("use_sim_time", False, False), ("seed", True, False)])
def test_the_plant_refuses_sim_time_only(name, value, refused):
    reason = sim_time_refusal(name, value)
    assert (reason is not None) is refused
    if refused:
        assert "plant_node is the clock source" in reason and "clock:=lockstep" in reason
