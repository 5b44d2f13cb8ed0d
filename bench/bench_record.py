#!/usr/bin/env python3
"""Recording cost: CPU time per recorded message, and loop latency p99 with and without the recorder.

The loop is an emulated graph on the real topic contract (JointState, contract QoS, separate
processes, Fast DDS over loopback): a 200 Hz "plant" publishes ``measurement``, ``plant/truth`` and
``plant/timing``; an "eso" relays each measurement to ``estimate``; a "controller" answers each
estimate with ``valve_command`` and ``controller/diagnostics``; a "reference" publishes
``reference`` at 200 Hz. Loop latency = plant's time from publishing measurement k to receiving the
valve command with stamp k (3 hops, like the real graph). The recorder
(``python -m pneumatic_control.bag.recorder``) records all 7 topics = 1400 msg/s.

Runs alternate (without, with, without, with, ...) so drift on a noisy machine hits both.
CPU per message = recorder process CPU (user + sys, from /proc) over the recording window / messages
recorded in it.

    unshare -n sh -c 'ip link set lo up && exec env PYTHONPATH=. .venv/bin/python bench/bench_record.py'

Options: --duration S (per run, default 15), --repeats N (pairs, default 2).
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))


# -- roles (each one a separate process) --------------------------------------------------------
def role_main(role: str, namespace: str, ticks: int, out: str | None) -> int:
    import numpy as np
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.node import Node

    from pneumatic_msgs_py import topics as tp

    rclpy.init()
    node = Node(f"bench_{role}", namespace=namespace)
    q, pq = tp.CONTROL_QOS, tp.PUBLISHER_QOS  # subscriptions, publishers (as the nodes)
    done = {"flag": False}
    if role == "eso":
        pub = node.create_publisher(tp.JointState, tp.ESTIMATE.name, pq)

        def on_meas(m):
            pub.publish(tp.encode(tp.ESTIMATE, (m.position[0], 0.0, 0.0, 0.0, 0.0),
                                  tp.stamp_to_ns(m.header.stamp)))
        node.create_subscription(tp.JointState, tp.MEASUREMENT.name, on_meas, q)
    elif role == "controller":
        cmd = node.create_publisher(tp.JointState, tp.VALVE_COMMAND.name, pq)
        diag = node.create_publisher(tp.JointState, tp.CONTROLLER_DIAGNOSTICS.name, pq)
        labels = [f for f, _ in tp.DIAGNOSTIC_FIELDS["bsmc"]]

        def on_est(m):
            s = tp.stamp_to_ns(m.header.stamp)
            cmd.publish(tp.encode(tp.VALVE_COMMAND, (1.0, 1.0), s))
            diag.publish(tp.encode(tp.CONTROLLER_DIAGNOSTICS, (0, 0, 0, 0, 1.0, 0), s, fields=labels))
        node.create_subscription(tp.JointState, tp.ESTIMATE.name, on_est, q)
    elif role == "reference":
        pub = node.create_publisher(tp.JointState, tp.REFERENCE.name, pq)
        node.create_timer(0.005, lambda: pub.publish(
            tp.encode(tp.REFERENCE, (0.1, 0.0, 0.0, 0.0), time.time_ns())))
    elif role == "plant":
        meas = node.create_publisher(tp.JointState, tp.MEASUREMENT.name, pq)
        truth = node.create_publisher(tp.JointState, tp.TRUTH.name, pq)
        timing = node.create_publisher(tp.JointState, tp.TIMING.name, pq)
        sent: dict[int, float] = {}
        stamps: list[int] = []
        lat: list[float] = []
        state = {"k": 0, "started": False}

        def on_cmd(m):
            s = tp.stamp_to_ns(m.header.stamp)
            t0 = sent.pop(s, None)
            if t0 is not None:
                lat.append(time.monotonic() - t0)
        node.create_subscription(tp.JointState, tp.VALVE_COMMAND.name, on_cmd, q)

        need = int(os.environ.get("BENCH_EXTRA_SUBS", "0"))  # the recorder, if it runs
        go = {"flag": False}
        threading.Thread(target=lambda: (sys.stdin.readline(), go.update(flag=True)),
                         daemon=True).start()

        def tick():
            if not state["started"]:  # wait for "go" and a connected loop before counting
                if not go["flag"] or meas.get_subscription_count() < 1 + need \
                        or truth.get_subscription_count() < need \
                        or timing.get_subscription_count() < need \
                        or node.count_publishers(tp.VALVE_COMMAND.name) < 1:
                    return
                state["started"] = True
                print("started", flush=True)
            if state["k"] >= ticks:
                done["flag"] = True
                return
            s = time.time_ns()
            sent[s] = time.monotonic()
            stamps.append(s)
            meas.publish(tp.encode(tp.MEASUREMENT, (0.1, 2e5, 2e5, 1.0, 4.1e6), s))
            truth.publish(tp.encode(tp.TRUTH, (0.1, 0, 0, 2e5, 2e5, 1.0, 0, 0), s))
            timing.publish(tp.encode(tp.TIMING, (lat[-1] if lat else float("nan"), 0, 0, 0.005), s))
            state["k"] += 1
        node.create_timer(0.005, tick)
    # writer side: a reliable volatile writer sends only to readers it has matched itself, some
    # 70 ms after the reader matched it (bench_discovery.py); say "ready" once every writer of
    # this role has its subscribers (the loop's reader + the recorder, if it runs)
    need = int(os.environ.get("BENCH_EXTRA_SUBS", "0"))
    writers = {"eso": [(pub, 1 + need)] if role == "eso" else [],
               "controller": [(cmd, 1 + need), (diag, need)] if role == "controller" else [],
               "reference": [(pub, need)] if role == "reference" else []}.get(role, [])
    if role != "plant":
        def ready() -> None:
            if not done.get("ready") and all(w.get_subscription_count() >= n for w, n in writers):
                done["ready"] = True
                print("ready", flush=True)
        node.create_timer(0.01, ready)
    try:
        while rclpy.ok() and not done["flag"]:
            rclpy.spin_once(node, timeout_sec=0.1)
        if role == "plant":
            t_end = time.monotonic() + 1.0  # answers in flight
            while time.monotonic() < t_end and sent and len(lat) < ticks:
                rclpy.spin_once(node, timeout_sec=0.05)
            a = np.asarray(lat)
            res = {"ticks": ticks, "answered": int(a.size),
                   "p50_ms": float(np.percentile(a, 50) * 1e3), "p99_ms": float(np.percentile(a, 99) * 1e3),
                   "max_ms": float(a.max() * 1e3), "over_5ms": int((a > 0.005).sum()),
                   "stamps": stamps}
            Path(out).write_text(json.dumps(res))
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


# -- driver -------------------------------------------------------------------------------------
def _cpu_seconds(pid: int) -> float:
    """user + sys CPU of a process (and its waited-for children), s, from /proc/<pid>/stat."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    ticks = sum(int(x) for x in fields[11:15])  # utime stime cutime cstime
    return ticks / os.sysconf("SC_CLK_TCK")


def one_run(with_recorder: bool, duration: float, tmp: Path, env: dict[str, str], idx: int) -> dict:
    ns = "/bench"
    ticks = int(duration * 200)
    out = tmp / f"lat_{idx}.json"
    me = [sys.executable, str(Path(__file__).resolve()), "--role"]
    procs = []
    rec = None
    bag = tmp / f"bag_{idx}"
    env = dict(env, BENCH_EXTRA_SUBS="1" if with_recorder else "0")
    try:
        if with_recorder:
            rec = subprocess.Popen([sys.executable, "-m", "pneumatic_control.bag.recorder", str(bag),
                                    "--namespace", ns], env=env, stdout=subprocess.PIPE, text=True)
            line = rec.stdout.readline()
            assert line.startswith("recording "), line
        roles = [subprocess.Popen(me + [role, "--namespace", ns], env=env, stdout=subprocess.PIPE, text=True)
                 for role in ("eso", "controller", "reference")]
        procs.extend(roles)
        plant = subprocess.Popen(me + ["plant", "--namespace", ns, "--ticks", str(ticks), "--out", str(out)],
                                 env=env, stdout=subprocess.PIPE, stdin=subprocess.PIPE, text=True)
        procs.append(plant)
        if with_recorder:  # the recording window starts once the recorder matched every topic
            line = rec.stdout.readline()
            assert line.startswith("matched 7 topics"), line
        for r in roles:  # ... and every writer matched its readers (the plant checks its own)
            assert r.stdout.readline().strip() == "ready"
        plant.stdin.write("go\n")
        plant.stdin.flush()
        assert plant.stdout.readline().strip() == "started"
        cpu0 = _cpu_seconds(rec.pid) if rec else 0.0
        t0 = time.monotonic()
        plant.wait(timeout=duration + 60)
        wall = time.monotonic() - t0
        cpu1 = _cpu_seconds(rec.pid) if rec else 0.0
        res = json.loads(out.read_text())
        res["wall_s"] = wall
        if rec:
            rec.send_signal(signal.SIGINT)
            tail = rec.communicate(timeout=60)[0].strip().splitlines()
            res["recorder_says"] = tail[-1].split("; ", 1)[-1] if tail else "?"
            from pneumatic_control.bag.reader import open_bag
            b = open_bag(bag)
            # messages recorded while the plant ran: log times inside the window
            res["recorded"] = len(b.messages)
            res["per_topic"] = {t.rsplit("/", 1)[-1]: c for t, c in b.counts.items()}
            res["missing_detail"] = _missing_detail(b, res["stamps"])
            res["recorder_cpu_s"] = cpu1 - cpu0
            res["msgs_in_window"] = 7 * ticks
            res["cpu_us_per_msg"] = 1e6 * (cpu1 - cpu0) / (7 * ticks)
            res["bag_bytes"] = b.mcap_path.stat().st_size
        return res
    finally:
        for p in procs:
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        for p in procs:
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
        if rec is not None and rec.poll() is None:
            rec.kill()
        shutil.rmtree(bag, ignore_errors=True)


LOOP_TOPICS = ("measurement", "plant/truth", "plant/timing", "estimate", "valve_command",
               "controller/diagnostics")


def _missing_detail(bag, stamps: list[int]) -> dict[str, list[int]]:
    """Per loop topic: indices (sample k) of the plant's ticks whose message is not in the bag."""
    index = {s: k for k, s in enumerate(stamps)}
    out = {}
    for name in LOOP_TOPICS:
        have = set(int(x) for x in bag.samples(name, "/bench").stamp_ns)
        gone = sorted(k for s, k in index.items() if s not in have)
        if gone:
            out[name] = gone
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--role", choices=["plant", "eso", "controller", "reference"])
    ap.add_argument("--namespace", default="/bench")
    ap.add_argument("--ticks", type=int, default=0)
    ap.add_argument("--out", default=None)
    ap.add_argument("--duration", type=float, default=15.0, help="s per run (default 15)")
    ap.add_argument("--repeats", type=int, default=2, help="pairs of runs (default 2)")
    a = ap.parse_args()
    if a.role:
        return role_main(a.role, a.namespace, a.ticks, a.out)

    from pneumatic_control.nodes.env import isolated_env
    env = isolated_env()
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(REPO), env.get("PYTHONPATH", "")) if p)
    print(f"command : {' '.join([Path(sys.executable).name] + sys.argv)}")
    print(f"machine : nproc={os.cpu_count()} python={platform.python_version()} "
          f"platform={platform.platform()}")
    print(f"setup   : emulated 4-process graph at 200 Hz on the contract topics, {a.duration:g} s "
          f"per run, {a.repeats} pairs, ROS_DOMAIN_ID={env['ROS_DOMAIN_ID']}, localhost only")
    runs = {False: [], True: []}
    with tempfile.TemporaryDirectory() as td:
        idx = 0
        for _ in range(a.repeats):
            for with_rec in (False, True):
                r = one_run(with_rec, a.duration, Path(td), env, idx)
                idx += 1
                runs[with_rec].append(r)
                if with_rec:
                    r["missing"] = sum(len(v) for v in r["missing_detail"].values())
                extra = (f", recorder {r['cpu_us_per_msg']:.1f} us CPU/msg, {r['recorded']} msgs "
                         f"in bag ({r['missing']} of the {6 * r['ticks']} loop messages missing"
                         + "".join(f"; {t}: sample(s) {v[:5]}" for t, v in r["missing_detail"].items())
                         + f"; recorder: {r['recorder_says']}), "
                         f"{r['bag_bytes'] / 1e6:.2f} MB" if with_rec else "")
                print(f"run {idx}: recorder={'on ' if with_rec else 'off'} loop latency p50 "
                      f"{r['p50_ms']:.3f} ms, p99 {r['p99_ms']:.3f} ms, max {r['max_ms']:.1f} ms, "
                      f"{r['answered']}/{r['ticks']} answered, {r['over_5ms']} over 5 ms{extra}",
                      flush=True)
    import numpy as np
    p99_off = float(np.median([r["p99_ms"] for r in runs[False]]))
    p99_on = float(np.median([r["p99_ms"] for r in runs[True]]))
    cpu = float(np.median([r["cpu_us_per_msg"] for r in runs[True]]))
    missing = sum(r["missing"] for r in runs[True])
    print(f"result  : {missing} loop messages missing from the bags "
          f"(of {sum(6 * r['ticks'] for r in runs[True])} published)")
    print(f"result  : recorder CPU {cpu:.1f} us per recorded message (median of {a.repeats} runs; "
          f"{cpu * 1400 / 1e4:.1f} % of one core at 1400 msg/s)")
    print(f"result  : loop latency p99 without recorder {p99_off:.3f} ms, with recorder {p99_on:.3f} ms "
          f"({100 * (p99_on / p99_off - 1):+.1f} %; goal < +10 %)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
