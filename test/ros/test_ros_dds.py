"""The DDS settings of pneumatic_msgs_py.dds, over real Fast DDS between two processes.

A reliable reader (a lockstep node's subscription) whose process is stopped while a writer goes on
publishing must have new samples soon after it continues. With Fast DDS's default heartbeat
period (3 s) this reader, once its buffers were worked off, held every later sample until the
writer's next heartbeat: 0.92-2.7 s without a sample in 6 runs of 6 (this test and a longer
writer, with ``FASTRTPS_DEFAULT_PROFILES_FILE`` pointed at a profile that changes nothing;
docs/ROS.md "A stopped reader"). With the package's profile (50 ms) the longest pause was 15 ms. The probe processes are ``dds_probe.py``.
"""
from __future__ import annotations

import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from pneumatic_msgs_py import dds
from rostest_helpers import child_env

pytestmark = [pytest.mark.ros, pytest.mark.slow]

PROBE = str(Path(__file__).with_name("dds_probe.py"))
SAMPLES, PERIOD_S = 2000, 0.002  #: what the writer publishes (about 400 Hz: a lockstep run's pace)
STOP_S = 1.5  #: s the reader's process is stopped (SIGSTOP) while the writer publishes


def _wait(cond, timeout: float, what) -> None:
    deadline = time.monotonic() + timeout
    while not cond():
        assert time.monotonic() < deadline, what()
        time.sleep(0.01)


def test_the_package_profile_is_the_default_unless_the_user_has_one():
    env: dict[str, str] = {}
    assert dds.use_profile(env) == str(dds.PROFILES_FILE) == env[dds.PROFILES_ENV]
    assert dds.PROFILES_FILE.is_file()
    text = dds.PROFILES_FILE.read_text()
    assert f"<nanosec>{int(round(dds.HEARTBEAT_PERIOD_S * 1e9))}</nanosec>" in text
    assert text.count('is_default_profile="true"') == 1 and "<participant" not in text  # writers only
    mine = {dds.PROFILES_ENV: "/etc/my_profiles.xml"}
    assert dds.use_profile(mine) == "/etc/my_profiles.xml" == mine[dds.PROFILES_ENV]
    other = {"RMW_IMPLEMENTATION": "rmw_cyclonedds_cpp"}
    assert dds.use_profile(other) is None and dds.PROFILES_ENV not in other


def test_fast_dds_loads_the_package_profile_without_an_error(domain_id):
    env = child_env(domain_id)
    env[dds.PROFILES_ENV] = str(dds.PROFILES_FILE)
    r = subprocess.run([sys.executable, "-c", "import rclpy; rclpy.init(); rclpy.create_node('p'); print('up')"],
                       env=env, capture_output=True, text=True, timeout=60)
    out = r.stdout + r.stderr
    assert r.returncode == 0 and "up" in r.stdout, out
    assert "XMLPARSER" not in out and "Error" not in out, out  # (a bad element: "[XMLPARSER Error] ...")


@pytest.mark.parametrize("text", ["<profiles><participant profile_name='p' is_default_profile='true'>"
                                  "<rtps><builtin><bogus/></builtin></rtps></participant></profiles>",
                                  "not xml at all \x00"])
def test_a_broken_profile_of_the_users_is_reported_and_the_node_still_runs(domain_id, tmp_path, text):
    bad = tmp_path / "profiles.xml"
    bad.write_text(text)
    env = child_env(domain_id)
    env[dds.PROFILES_ENV] = str(bad)  # the user's: it rules, whatever it holds
    proc = subprocess.Popen([sys.executable, "-m", "pneumatic_control.nodes.reference_node"], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        time.sleep(3.0)  # (up and spinning by then: a node starts in about 1 s here)
        assert proc.poll() is None, proc.communicate()[0]  # still running, on Fast DDS's defaults
    finally:
        proc.send_signal(signal.SIGINT)
        out = proc.communicate(timeout=20)[0]
    assert proc.returncode == 0 and "Traceback" not in out, out
    assert "XMLPARSER" in out or "Error" in out, out  # Fast DDS says what it could not read


def test_a_stopped_reliable_reader_has_new_samples_soon_after_it_continues(domain_id):
    env = child_env(domain_id)
    env.pop(dds.PROFILES_ENV, None)  # what the nodes do: the package's profile
    lines: dict[str, list[str]] = {"read": [], "write": []}
    procs = {role: subprocess.Popen([sys.executable, PROBE, *args], env=env, stdout=subprocess.PIPE,
                                    stderr=subprocess.STDOUT, text=True)
             for role, args in (("read", ["read"]), ("write", ["write", str(SAMPLES), str(PERIOD_S)]))}
    for role, p in procs.items():
        threading.Thread(target=lambda p=p, out=lines[role]: out.extend(iter(p.stdout.readline, "")),
                         daemon=True).start()
    arrivals = lambda: [ln.split() for ln in list(lines["read"]) if ln.startswith("ARRIVAL ")]  # noqa: E731
    try:
        _wait(lambda: len(arrivals()) >= 200, 60.0, lambda: f"reader: {lines['read'][-5:]}")
        procs["read"].send_signal(signal.SIGSTOP)
        time.sleep(STOP_S)
        t_cont = time.monotonic()
        procs["read"].send_signal(signal.SIGCONT)
        _wait(lambda: "WROTE\n" in lines["write"], 60.0, lambda: f"writer: {lines['write'][-5:]}")
        time.sleep(0.5)
    finally:
        for p in procs.values():
            p.send_signal(signal.SIGCONT)
            p.send_signal(signal.SIGINT)
        for p in procs.values():
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
    got = [(float(t), int(v)) for _, t, v in arrivals()]
    after = [t for t, _ in got if t > t_cont]
    values = [v for _, v in got]
    pauses = [b - a for a, b in zip([t_cont] + after, after)]
    print(f"after SIGCONT: {len(after)} samples, longest pause {max(pauses) * 1e3:.0f} ms; "
          f"{len(got)} of {SAMPLES} samples in all (the rest overwritten in the reader's history)")
    assert values == sorted(values) and values[-1] == SAMPLES - 1, values[-5:]
    assert max(pauses) < 0.5, f"the reader waited {max(pauses):.2f} s for new samples after SIGCONT"
