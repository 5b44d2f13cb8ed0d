#!/usr/bin/env python3
"""A reliable reader stopped while its writer goes on: how long after SIGCONT until new samples?

Two processes (``dds_probe.py``) with the 200 Hz topics' QoS: a writer publishing 2000 samples
about every 2 ms, and a reliable KEEP_LAST(100) reader (a lockstep node's subscription) that is
SIGSTOPped for 1.5 s after its 200th sample. Prints, per run, the longest pause between samples
after SIGCONT and how many samples reached the reader. With Fast DDS's default heartbeat period
(3 s) a reader that lost a sample at the transport holds every later one until the writer's next
heartbeat; ``--heartbeat-ms N`` runs both processes with a profile setting the data writers'
``heartbeatPeriod`` to N ms instead (docs/ROS.md "A stopped reader").

    scripts/isolated .venv/bin/python bench/bench_stopped_reader.py [--runs 3] [--heartbeat-ms 50]
"""
from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))
from scratch import header  # noqa: E402

REPO = Path(__file__).resolve().parent.parent
PROBE = str(Path(__file__).with_name("dds_probe.py"))
SAMPLES, PERIOD_S, STOP_S = 2000, 0.002, 1.5

PROFILE = """<?xml version="1.0" encoding="UTF-8" ?>
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <data_writer profile_name="bench_writer" is_default_profile="true">
    <times><heartbeatPeriod><sec>0</sec><nanosec>{ns}</nanosec></heartbeatPeriod></times>
  </data_writer>
</profiles>
"""


def run(env: dict[str, str]) -> tuple[float, int]:
    """(longest pause after SIGCONT in s, samples received)."""
    lines: dict[str, list[str]] = {"read": [], "write": []}
    procs = {role: subprocess.Popen([sys.executable, PROBE, *args], env=env, stdout=subprocess.PIPE,
                                    stderr=subprocess.STDOUT, text=True)
             for role, args in (("read", ["read"]), ("write", ["write", str(SAMPLES), str(PERIOD_S)]))}
    for role, p in procs.items():
        threading.Thread(target=lambda p=p, out=lines[role]: out.extend(iter(p.stdout.readline, "")),
                         daemon=True).start()

    def arrivals() -> list[tuple[float, int]]:
        return [(float(w[1]), int(w[2])) for w in (ln.split() for ln in list(lines["read"]))
                if w and w[0] == "ARRIVAL"]
    try:
        deadline = time.monotonic() + 60
        while len(arrivals()) < 200:
            if time.monotonic() > deadline:
                raise SystemExit(f"bench_stopped_reader: no samples reached the reader: {lines['read'][-3:]}")
            time.sleep(0.01)
        procs["read"].send_signal(signal.SIGSTOP)
        time.sleep(STOP_S)
        t_cont = time.monotonic()
        procs["read"].send_signal(signal.SIGCONT)
        while "WROTE\n" not in lines["write"] and time.monotonic() < deadline + 60:
            time.sleep(0.01)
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
    got = arrivals()
    after = [t for t, _ in got if t > t_cont]
    pauses = [b - a for a, b in zip([t_cont] + after, after)]
    return max(pauses) if pauses else float("nan"), len(got)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=3, help="runs (default 3)")
    ap.add_argument("--heartbeat-ms", type=float, default=None,
                    help="data writers' heartbeat period, ms (default: Fast DDS's own, 3000 ms)")
    a = ap.parse_args(argv)
    if a.runs < 1:
        ap.error("--runs must be >= 1")
    if a.heartbeat_ms is not None and not 0 < a.heartbeat_ms <= 60_000:
        ap.error("--heartbeat-ms must be in (0, 60000]")
    print(header(), flush=True)
    from pneumatic_control.nodes.env import isolated_env
    with tempfile.TemporaryDirectory(prefix="stopped-reader-") as tmp:
        env = isolated_env()
        env["PYTHONPATH"] = os.pathsep.join(p for p in (str(REPO), env.get("PYTHONPATH", "")) if p)
        env.pop("FASTRTPS_DEFAULT_PROFILES_FILE", None)
        if a.heartbeat_ms is not None:
            path = Path(tmp) / "profile.xml"
            path.write_text(PROFILE.format(ns=int(round(a.heartbeat_ms * 1e6))))
            env["FASTRTPS_DEFAULT_PROFILES_FILE"] = str(path)
        hb = f"{a.heartbeat_ms:g} ms" if a.heartbeat_ms is not None else "Fast DDS's default (3 s)"
        print(f"writer {SAMPLES} samples every {PERIOD_S * 1e3:g} ms, reader stopped {STOP_S:g} s; "
              f"heartbeat period {hb}")
        for i in range(a.runs):
            pause, n = run(env)
            print(f"run {i + 1}: longest pause after SIGCONT {pause * 1e3:.0f} ms; {n} of {SAMPLES} "
                  "samples reached the reader", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
