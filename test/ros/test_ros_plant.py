"""plant_node over real DDS against scripted controllers: the watchdog (on its own deadline, also
when the plant's loop stops), use_sim_time refused, e-stop / reset / latched faults, controller
kill and stop/continue, the catch-up after the plant itself stalls; on simulated time
(``clock:=lockstep``): ``/clock``, and the wall-clock timeout taking the safe path."""
from __future__ import annotations

import math
import os
import re
import signal
import time

import pytest

from pneumatic_control.harness import forkserver

from plant_rig import PlantRig
from pneumatic_control.harness import run_graph
from rostest_helpers import child_env, node_cmd

pytestmark = pytest.mark.ros

TS = 0.005
#: The issue's bound: the valve is at 0 V within 3 periods of the watchdog's deadline.
SAFE_WITHIN_MS = 15.0


def trips(out: str) -> int:
    return int(re.search(r"watchdog tripped (\d+) times", out).group(1))


TRIP = re.compile(r"watchdog: .*?valve to 0 V from sample (\d+), ([\d.]+) ms after the deadline \(([a-z ]+)\)")


def trip_lines(out: str) -> list[tuple[int, float, str]]:
    """(first safe sample, ms after the deadline, which check) of every trip line."""
    return [(int(a), float(b), c) for a, b, c in TRIP.findall(out)]


def one_line_per_episode(out: str, estops: int = 0) -> None:
    """Every trip is one line, every release one line (a controller of this test process may
    stall on a loaded machine: more episodes, never more lines per episode); ``estops``
    emergency stops, one line each, are episodes too."""
    n = trips(out)
    assert len(trip_lines(out)) == n and out.count("watchdog released") in (n + estops - 1, n + estops), out
    assert out.count("emergency stop: valve to 0 V") == estops, out


def first_trip_after(out: str, k: int) -> tuple[int, float, str]:
    after = [t for t in trip_lines(out) if t[0] >= k]
    assert after, out
    return after[0]


ANSWERED = 60  # samples the scripted controller answers with VOLTS, then it goes silent
VOLTS = 2.0
TIMEOUT_SAMPLES = 50  # command_timeout 0.25 s at 200 Hz


def test_valve_goes_to_zero_when_commands_stop(ros_context, node_env):
    """The controller stops: 0 V from the deadline (the last command's sample + command_timeout)
    on, within 3 periods; one trip line, and one non-finite command dropped and counted."""
    def answer(k):
        if k >= ANSWERED:
            return None
        return math.nan if k == ANSWERED // 2 else VOLTS

    with PlantRig(ros_context, node_env, {"command_timeout": "0.25", "duration": "1.0"}, answer) as rig:
        rig.wait_sample(199)
        time.sleep(0.2)
    out = rig.output
    # applied_voltage of sample k was held over [t_(k-1), t_k]: VOLTS while the newest command is
    # younger than the timeout, 0 V within 3 periods of the deadline (sample ANSWERED-1 + 50)
    deadline_k = ANSWERED - 1 + TIMEOUT_SAMPLES
    first = min(k for k, v in rig.applied.items() if v == VOLTS)  # (the first command may be late)
    assert first <= 10 and {v for k, v in rig.applied.items() if first <= k < deadline_k} == {VOLTS}, out
    assert {v for k, v in rig.applied.items() if k >= deadline_k + 3} == {0.0}, out
    assert out.count("watchdog: no fresh valve command") == 1 and trips(out) == 1, out
    k_safe, late_ms, _ = trip_lines(out)[0]
    # (the plant integrates interval k at the tick of k + 1: the trip may land in interval k - 1)
    assert deadline_k - 1 <= k_safe <= deadline_k + 3 and late_ms <= SAFE_WITHIN_MS, out
    assert "1 inputs dropped (non_finite 1)" in out and "valve_command: message dropped (non_finite)" in out, out


@pytest.mark.parametrize("fault", ["plant_stall@0.5:400", "clock_jump@0.5:-0.4"])
def test_watchdog_runs_when_the_plants_own_loop_stops(ros_context, node_env, fault):
    """The plant's sample loop blocks (or its clock jumps back) for 0.4 s: no sample, no tick,
    yet the watchdog thread puts the valve at 0 V within 3 periods of the deadline; the loop
    comes back and the valve with it (one release line)."""
    with PlantRig(ros_context, node_env, {"faults": fault, "duration": "1.5"}, lambda k: VOLTS) as rig:
        rig.wait_sample(299)
        time.sleep(0.2)
    out = rig.output
    assert f"fault injected at sample 100: {fault}" in out, out
    k_safe, late_ms, by = first_trip_after(out, 95)
    assert k_safe <= 101 and by in ("watchdog process", "wall clock") and late_ms <= SAFE_WITHIN_MS, out
    one_line_per_episode(out)
    assert rig.applied[299] == VOLTS


def test_use_sim_time_is_refused_at_startup(node_env):
    p = forkserver.run(node_cmd("pneumatic_sim.nodes.plant_node", "-p", "use_sim_time:=true"),
                       env=node_env, capture_output=True, text=True, timeout=60)
    assert p.returncode == 2, p.stderr
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert lines == ["plant_node: error: plant_node is the clock source of the graph and cannot run on "
                     "use_sim_time; use clock:=lockstep for simulated time (it publishes /clock)"], p.stderr
    assert "Traceback" not in p.stdout + p.stderr


def test_use_sim_time_flip_at_runtime_is_refused_and_the_plant_runs_on(ros_context, node_env):
    """``ros2 param set /plant_node use_sim_time true``: refused with the reason; samples go on."""
    with PlantRig(ros_context, node_env, {"duration": "20.0"}, lambda k: 0.5) as rig:
        rig.wait_sample(50)
        res = rig.set_param("use_sim_time", True)
        assert not res.successful and "plant_node is the clock source" in res.reason
        k = rig.newest
        rig.wait_sample(k + 100)
    assert rig.applied[k + 100] == 0.5, rig.output


def test_emergency_stop_latches_until_reset_then_resumes_slew_limited(ros_context, node_env):
    volts = 5.0
    with PlantRig(ros_context, node_env, {"duration": "20.0"}, lambda k: volts) as rig:
        rig.wait_sample(100)
        res = rig.trigger("emergency_stop")
        assert res.success and "latched until ~/reset" in res.message
        k_stop = rig.newest
        rig.wait_for(lambda: (rig.diag("valve") or (0,))[0] == 2, timeout=10, what="/diagnostics: valve ERROR")
        level, message, values = rig.diag("valve")
        assert "emergency stop" in message and values["state"] == "latched" and values["emergency stops"] == "1"
        rig.wait_sample(k_stop + 100)  # the controller commands all along: refused
        k_reset = rig.newest
        res = rig.trigger("reset")
        assert res.success and "until a fresh command" in res.message
        k_back = rig.newest  # (the answer may take a while on a loaded machine)
        rig.wait_sample(k_back + 60)
        rig.wait_for(lambda: (rig.diag("valve") or (2,))[0] == 0, timeout=10, what="/diagnostics: valve OK")
        res = rig.trigger("reset")
        assert not res.success and "nothing latched" in res.message
    out = rig.output
    held = [rig.applied[k] for k in range(k_stop + 2, k_reset + 1) if k in rig.applied]
    assert len(held) > 80 and set(held) == {0.0}, out
    after = [rig.applied[k] for k in range(k_reset, k_back + 60) if k in rig.applied]
    steps = [b - a for a, b in zip(after, after[1:])]
    assert max(abs(s) for s in steps) <= 2.0 and max(steps) > 0.5, (after, out)  # slew-limited resume
    assert after[-1] == volts, (after, out)
    assert re.search(r"inputs dropped \([^)]*latched \d+", out) and "1 e-stops, 1 resets" in out, out
    one_line_per_episode(out, estops=1)


def test_latch_faults_set_at_runtime_makes_a_trip_latch(ros_context, node_env):
    def answer(k):
        return None if 100 <= k < 160 else VOLTS  # 0.3 s of silence: longer than command_timeout

    with PlantRig(ros_context, node_env, {"duration": "20.0"}, answer) as rig:
        rig.wait_sample(20)
        assert rig.set_param("latch_faults", True).successful
        rig.wait_sample(260)
        assert {rig.applied[k] for k in range(170, 261) if k in rig.applied} == {0.0}  # latched
        assert rig.trigger("reset").success
        k = rig.newest
        rig.wait_sample(k + 40)
        assert rig.applied[k + 40] == VOLTS
    assert "latched until ~/reset" in rig.output, rig.output


def test_controller_kill_and_restart(ros_context, node_env):
    """SIGKILL of the controller: 0 V within 3 periods of the deadline. Its publisher lingers in
    the graph (no goodbye); the restarted controller (same name, new publisher) takes over once
    the valve went safe, slew-limited; a rogue with another name is refused all along."""
    with PlantRig(ros_context, node_env, {"duration": "60.0"}) as rig:  # (stopped when done)
        first = rig.controller_process(2.0)
        rig.wait_for(lambda: rig.applied.get(rig.newest) == 2.0, what="the first controller")
        rogue = rig.publisher("rogue")
        k0 = rig.newest
        while rig.newest < k0 + 100:  # the rogue commands the newest sample, 200 Hz
            rogue.publish(_cmd(rig, rig.newest, -8.0))
            time.sleep(0.005)
        first.kill()
        k_kill = rig.newest  # (this process may lag behind the plant on a loaded machine)
        rig.wait_sample(k_kill + 60)
        rig.controller_process(4.0)
        rig.wait_for(lambda: rig.applied.get(rig.newest) == 4.0, what="the restarted controller")
        k_back = rig.newest
    out = rig.output
    assert "commands now: it appeared after /controller_node" in out and "(a restart)" in out, out
    assert out.count("refused valve_command from /rogue") == 1, out
    # the kill's trip: the last one before the restart took over (a loaded machine may stall the
    # first controller before, each such stall one more episode)
    k_safe, late_ms, _ = [t for t in trip_lines(out) if t[0] < k_back][-1]
    assert k_safe >= k_kill - 30 and late_ms <= SAFE_WITHIN_MS, out
    assert {rig.applied[k] for k in range(k_safe + 1, k_safe + 40) if k in rig.applied} == {0.0}, out
    one_line_per_episode(out)
    seq = [rig.applied[k] for k in sorted(rig.applied) if k_kill <= k <= k_back]
    assert -8.0 not in seq and max(abs(b - a) for a, b in zip(seq, seq[1:])) <= 2.0, seq


def test_controller_stop_and_continue(ros_context, node_env):
    """SIGSTOP of the controller for 1 s: 0 V within 3 periods of the deadline; on SIGCONT its
    backlog of stale answers is dropped, the valve comes back once (one release line)."""
    with PlantRig(ros_context, node_env, {"duration": "60.0"}) as rig:  # (stopped when done)
        ctl = rig.controller_process(3.0)
        rig.wait_for(lambda: rig.applied.get(rig.newest) == 3.0, what="the controller")
        os.kill(ctl.pid, signal.SIGSTOP)
        k_stop = rig.newest
        rig.wait_sample(k_stop + 200)
        os.kill(ctl.pid, signal.SIGCONT)
        rig.wait_for(lambda: rig.applied.get(rig.newest) == 3.0, what="the controller again")
    out = rig.output
    k_safe, late_ms, _ = first_trip_after(out, k_stop - 5)
    assert late_ms <= SAFE_WITHIN_MS, out
    assert {rig.applied[k] for k in range(k_safe + 1, k_safe + 150) if k in rig.applied} == {0.0}, out
    one_line_per_episode(out)
    assert re.search(r"inputs dropped \([^)]*past \d+", out), out  # the backlog older than command_timeout


def _cmd(rig: PlantRig, k: int, volts: float):
    from pneumatic_msgs_py import topics as tp

    return tp.encode(tp.VALVE_COMMAND, (volts, volts), rig.stamp_of(k))


STOP_AT, STOP_S = 100, 0.25  # the plant process is stopped (SIGSTOP) for 0.25 s = 50 samples


@pytest.mark.parametrize("mode", ["lockstep", "hold"])
def test_catch_up_after_the_plant_itself_stalls(ros_context, node_env, mode):
    """A stall of the plant process: in lockstep the missed samples wait for their commands (none
    late); with hold they go out at once with the held command (all late)."""
    params = {"catch_up": mode, "catch_up_wait": "0.05", "duration": "1.5"}
    with PlantRig(ros_context, node_env, params, lambda k: 1.0) as rig:
        rig.wait_sample(STOP_AT)
        os.kill(rig.plant.pid, signal.SIGSTOP)
        time.sleep(STOP_S)  # (the stall being simulated, not a wait for a result)
        os.kill(rig.plant.pid, signal.SIGCONT)
        rig.wait_sample(299)
        time.sleep(0.3)
    out, late = rig.output, rig.late
    after = [late[k] for k in range(STOP_AT + 1, STOP_AT + 40) if k in late]
    assert len(after) > 30, out
    if mode == "lockstep":
        assert sum(after) <= 3, (after, out)
        assert "samples caught up (lockstep)" in out
    else:
        assert sum(after) >= 30, (after, out)
        assert "samples caught up (hold)" in out


def test_lockstep_publishes_clock_and_waits_for_each_command(ros_context, node_env):
    """Sim time: sample k stamped k Ts with /clock = k Ts, every command applied from the next
    sample on (none late), however slowly the scripted controller answers."""
    answer = lambda k: 0.01 * k  # noqa: E731
    with PlantRig(ros_context, node_env, {"clock": "lockstep", "duration": "0.5"}, answer, clock=True) as rig:
        rig.wait_sample(99)
        time.sleep(0.3)
    out = rig.output
    assert rig.clock == [k * 5_000_000 for k in range(100)], out
    assert rig.applied == {k: (0.0 if k == 0 else answer(k - 1)) for k in range(100)}, out
    assert set(rig.late.values()) == {0.0} and len(rig.late) >= 99, out
    assert "0 samples advanced on the 5 s wall-clock timeout" in out


def test_lockstep_timeout_takes_the_safe_path(ros_context, node_env):
    """Commands stop: each sample after the wall-clock timeout goes with the valve at 0 V (the
    first after 0.5 s, then one per Ts), counted and logged as one watchdog episode."""
    params = {"clock": "lockstep", "lockstep_timeout": "0.5", "duration": "1.0"}
    with PlantRig(ros_context, node_env, params, lambda k: VOLTS if k < ANSWERED else None) as rig:
        rig.wait_sample(199)
        time.sleep(0.3)
    out, applied = rig.output, rig.applied
    assert {v for k, v in applied.items() if 1 <= k <= ANSWERED} == {VOLTS}, out
    assert {v for k, v in applied.items() if k > ANSWERED} == {0.0}, out
    assert f"lockstep: no valve command for sample {ANSWERED} within 0.5 s: valve to 0 V" in out
    assert f"{200 - ANSWERED - 1} samples advanced on the 0.5 s wall-clock timeout" in out
    assert trips(out) == 1 and "(lockstep timeout)" in out, out


@pytest.mark.parametrize("what, answer, overloaded", [
    # answers the newest sample only, on time, skipping the 4 before it: runs behind
    ("every 5th sample answered", lambda k: 1.0 if k % 5 == 0 else None, True),
    # an outage (a controller stopped for a second), then every sample on time: the watchdog's
    ("1 s unanswered, then every sample", lambda k: None if 100 <= k < 300 else 1.0, False),
])
def test_skipped_samples_count_for_the_overload_check_only_near_an_answer(ros_context, node_env, what,
                                                                          answer, overloaded):
    """A controller that skips samples to answer the newest one is running behind: the skipped
    samples count as late, and the plant says it is overloaded; a second without any answer
    (stopped, restarted) is an outage, not an overload."""
    with PlantRig(ros_context, node_env, {"duration": "3.0"}, answer) as rig:
        rig.wait_sample(550)
        time.sleep(0.3)
    out = rig.output
    assert ("]: overloaded: " in out) is overloaded, (what, out)
    if overloaded:  # the valve held at 0 V for it (its commands refused while overloaded)
        assert re.search(r"inputs dropped \([^)]*overloaded \d+", out), out


def test_persistently_late_commands_are_reported_as_overload_and_its_end_too(domain_id, tmp_path):
    """Every command applied 8 ms after it came (a fault standing in for a starved loop) for
    3.5 s: the plant says it is overloaded (ERROR, logged with the cause; `pneumatic run` prints
    the lines) and holds the valve at 0 V; once the commands are on time again, it says it no
    longer is and the loop tracks again."""
    res = run_graph("1", "bsmc", duration=9.0, seed=3, composed=True, env=child_env(domain_id),
                    log_dir=tmp_path, params={"plant_node": {"faults": "command_delay@1:8;command_delay@4.5:0"}})
    assert res.clean_stop
    assert len(res.overload) == 2, res.overload
    assert res.overload[0].startswith("overloaded: ") and "load average" in res.overload[0]
    assert res.overload[1].startswith("no longer overloaded: valve commands on time again")
    log = open(res.nodes[0].log).read()
    assert "overloaded 1 times" in log and "overloaded " in log.split("inputs dropped (")[1]  # refused
    a = res.arrays
    during = (a["t"] > 2.0) & (a["t"] < 4.5)
    assert (abs(a["voltage"][during]) > 0).any()  # the controller kept commanding...
    after = a["t"] > 7.0  # ...and tracks again after the overload (leave: 4.5 s + 200 samples)
    assert abs(a["position"][after] - a["reference"][after]).max() < 0.01
