"""Faults, node kills and rogue inputs against the running graph: what the valve and the tracking do
(not a test; the figures of docs/RELIABILITY.md).

    scripts/isolated .venv/bin/python bench/bench_faults.py                 # every row, 6 s runs
    scripts/isolated .venv/bin/python bench/bench_faults.py --only supply,kill_controller --duration 4

Each row is one headless run of the graph (pneumatic_control.harness.run_graph: one process per
node, Fast DDS on localhost, a domain of its own, recorded to a bag) with one fault at ``--at`` s
of plant time: a plant fault through plant_node's ``faults`` parameter (pneumatic_sim.nodes.faults),
a node killed / stopped / added through the harness, or rogue ``valve_command`` messages from a
node of this process. Columns:

* valve safe after: samples from the fault to the valve at 0 V (the plant's log: watchdog trip or
  e-stop), ``-`` if it did not go safe (the loop could vouch for every command);
* max error: max |true position - reference| from the fault to the end of the run, mm (the plant's
  ``plant/truth``, so an encoder fault cannot hide it; reference evaluated offline);
* recovery: s from the end of the fault (its start, for a lasting one) until |error| stays under
  ``--threshold`` mm, ``never`` if it is over it at the end of the run;
* lost in the bag: messages the harness received that the bag does not hold (must be 0).

The machine's own timing is printed first (bench_loop.sleep_baseline: a bare 5 ms sleep loop);
read the rows against it.
"""
from __future__ import annotations

import argparse
import math
import os
import re
import shlex
import signal
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")  # this process's rogue node

from bench_loop import machine, sleep_baseline  # noqa: E402
from pneumatic_control.harness import run_graph  # noqa: E402
from pneumatic_control.core.scenarios import get_scenario  # noqa: E402
from pneumatic_msgs_py import topics as tp  # noqa: E402


@dataclass
class Row:
    """One fault of the table."""

    key: str
    label: str
    faults: tuple[str, ...] = ()  #: plant faults, times relative to the onset (s)
    length: float = 0.0  #: s the fault lasts (0: it lasts to the end, or is instantaneous)
    actions: tuple[tuple[float, Callable[[Any, "Rogue"], None]], ...] = ()  #: (s after onset, action)
    needs_rogue: bool = False


def _kill(name: str) -> Callable:
    return lambda h, _r: h.signal(name, signal.SIGKILL)


def _restart(name: str) -> Callable:
    return lambda h, _r: h.restart(name)


def _sig(name: str, sig: int) -> Callable:
    return lambda h, _r: h.signal(name, sig)


ROWS = (
    Row("nominal", "none (nominal run)"),
    Row("supply", "supply pressure 4 -> 3 MPa", ("supply_pressure@0:3e6",)),
    Row("load", "load step +200 N", ("load@0:200",)),
    Row("dropout", "encoder dropout 200 ms", ("encoder_dropout@0:200",), 0.2),
    Row("freeze", "encoder freeze 500 ms", ("encoder_freeze@0:500",), 0.5),
    Row("bias", "pressure sensor bias +50 kPa (both)", ("pressure_bias@0:5e4",)),
    Row("pfail", "pressure sensor 2 fails (NaN)", ("pressure_fail@0:2",)),
    Row("delay", "command delay 10 ms", ("command_delay@0:10",)),
    Row("stall", "plant loop stalls 300 ms", ("plant_stall@0:300",), 0.3),
    Row("clock", "plant clock jumps back 0.3 s", ("clock_jump@0:-0.3",), 0.3),
    Row("kill_controller", "controller SIGKILL, restart after 0.5 s", (), 0.5,
        ((0.0, _kill("controller_node")), (0.5, _restart("controller_node")))),
    Row("kill_eso", "eso SIGKILL, restart after 0.5 s", (), 0.5,
        ((0.0, _kill("eso_node")), (0.5, _restart("eso_node")))),
    Row("stop_controller", "controller SIGSTOP 1 s, SIGCONT", (), 1.0,
        ((0.0, _sig("controller_node", signal.SIGSTOP)), (1.0, _sig("controller_node", signal.SIGCONT)))),
    Row("stop_eso", "eso SIGSTOP 1 s, SIGCONT", (), 1.0,
        ((0.0, _sig("eso_node", signal.SIGSTOP)), (1.0, _sig("eso_node", signal.SIGCONT)))),
    Row("second_controller", "second controller_node (PID) in the namespace", (), 0.0,
        ((0.0, lambda h, _r: h.add("controller_pid", "controller_node", {"controller": "pid"})),)),
    Row("rogue_future", "rogue: 5 V stamped 1e6 samples ahead, 0.5 s at 200 Hz", (), 0.5,
        ((0.0, lambda _h, r: r.start("future")), (0.5, lambda _h, r: r.stop())), True),
    Row("rogue_volts", "rogue: 1e6 V 2 samples ahead and for the newest sample", (), 0.5,
        ((0.0, lambda _h, r: r.start("volts")), (0.5, lambda _h, r: r.stop())), True),
    Row("rogue_malformed", "rogue: malformed valve_command (labels, lengths)", (), 0.5,
        ((0.0, lambda _h, r: r.start("malformed")), (0.5, lambda _h, r: r.stop())), True),
    Row("estop", "~/emergency_stop, ~/reset after 1 s", (), 1.0,
        ((0.0, lambda _h, r: r.trigger("emergency_stop")), (1.0, lambda _h, r: r.trigger("reset"))), True),
)


class Rogue:
    """A node of this process on the run's domain: rogue valve commands and service calls."""

    def __init__(self, domain_id: int, namespace: str) -> None:
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        from rclpy.signals import SignalHandlerOptions

        self.ctx = Context()
        rclpy.init(context=self.ctx, domain_id=domain_id, signal_handler_options=SignalHandlerOptions.NO)
        self.node = Node("rogue", namespace=namespace, context=self.ctx)
        self.ns = namespace
        self.newest = None
        self.mode: str | None = None
        self.sent = 0
        self.pub = self.node.create_publisher(tp.VALVE_COMMAND.msg_type, tp.VALVE_COMMAND.name, tp.PUBLISHER_QOS)  # (the contract publisher profile: the recorder sees it too)
        self.node.create_subscription(tp.MEASUREMENT.msg_type, tp.MEASUREMENT.name, self._on_meas, tp.CONTROL_QOS)
        self.ex = SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(self.node)
        self._done = threading.Event()
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _spin(self) -> None:
        while not self._done.is_set():
            self.ex.spin_once(timeout_sec=0.05)

    def _on_meas(self, msg: Any) -> None:
        stamp, _ = tp.decode(tp.MEASUREMENT, msg)
        self.newest = stamp
        if self.mode is None:
            return
        period = int(round(1e9 / tp.RATE_HZ))
        if self.mode == "future":
            out = [tp.encode(tp.VALVE_COMMAND, (5.0, 5.0), stamp + 10**6 * period)]
        elif self.mode == "volts":
            out = [tp.encode(tp.VALVE_COMMAND, (1e6, 1e6), stamp + 2 * period),
                   tp.encode(tp.VALVE_COMMAND, (1e6, 1e6), stamp)]
        else:
            bad = tp.encode(tp.VALVE_COMMAND, (5.0, 5.0), stamp)
            bad.name = ["volts", "unsaturated_voltage"]
            short = tp.encode(tp.VALVE_COMMAND, (5.0, 5.0), stamp)
            short.position = [5.0]
            out = [bad, short]
        for m in out:
            self.pub.publish(m)
        self.sent += len(out)

    def start(self, mode: str) -> None:
        self.mode = mode

    def stop(self) -> None:
        self.mode = None

    def trigger(self, service: str) -> None:
        from std_srvs.srv import Trigger

        name = f"{self.ns.rstrip('/')}/plant_node/{service}"
        cli = self.node.create_client(Trigger, name)
        if not cli.wait_for_service(timeout_sec=5.0):
            raise RuntimeError(f"no service {name}")
        cli.call_async(Trigger.Request())  # (answered in the executor thread)

    def close(self) -> None:
        import rclpy

        self._done.set()
        self.thread.join(timeout=2.0)
        self.ex.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.ctx)


@dataclass
class Outcome:
    row: Row
    safe_after: int | None = None  #: samples
    max_error_mm: float = math.nan
    recovery_s: float | None = math.nan  #: None: never
    lost: int | None = None
    note: str = ""
    extra: dict[str, Any] = field(default_factory=dict)


def run_row(row: Row, args: argparse.Namespace) -> Outcome:
    rate = tp.RATE_HZ
    onset = int(round(args.at * rate))
    faults = {"faults": ";".join(_shift(f, args.at) for f in row.faults)} if row.faults else {}
    work = Path(tempfile.mkdtemp(prefix=f"bench_faults_{row.key}_"))
    rogue: list[Rogue] = []
    todo = sorted(((onset + int(round(dt * rate)), fn) for dt, fn in row.actions), key=lambda a: a[0])

    def during(h: Any) -> None:
        if row.needs_rogue and not rogue:
            rogue.append(Rogue(h.plan.domain_id, h.plan.namespace))
        while todo and h.samples >= todo[0][0]:
            todo.pop(0)[1](h, rogue[0] if rogue else None)

    try:
        res = run_graph(args.case, args.controller, duration=args.duration, seed=args.seed,
                        params={"plant_node": faults} if faults else None, record_dir=work / "bag",
                        log_dir=work / "logs", during=during)
    except Exception as exc:  # noqa: BLE001  (a row that cannot run says why)
        return Outcome(row, note=f"run failed: {exc}".splitlines()[0][:160])
    finally:
        for r in rogue:
            r.close()
    out = Outcome(row)
    log = (work / "logs" / "plant_node.log").read_text(errors="replace")
    out.safe_after = _safe_after(log, onset)
    out.max_error_mm, out.recovery_s = _tracking(res, args, onset, onset + int(round(row.length * rate)))
    out.lost = _lost_in_bag(res, work / "bag")
    out.note = "" if res.clean_stop else "not every node stopped cleanly"
    return out


def _shift(spec: str, at: float) -> str:
    kind, rest = spec.split("@", 1)
    t, _, args = rest.partition(":")
    return f"{kind}@{float(t) + at:g}" + (f":{args}" if args else "")


def _safe_after(log: str, onset: int) -> int | None:
    """Samples from ``onset`` to the first trip or e-stop at or after it (the plant's log)."""
    for m in re.finditer(r"(?:watchdog|emergency stop).*?valve to 0 V from sample (\d+)", log):
        k = int(m.group(1))
        if k >= onset:
            return k - onset
    return None


def _tracking(res: Any, args: argparse.Namespace, onset: int, end: int) -> tuple[float, float | None]:
    import numpy as np

    truth = res.samples[tp.TRUTH.name]
    if not truth:
        return math.nan, None
    period = int(round(1e9 / res.rate_hz))
    t0 = truth[0][0]
    ks = np.array([(s - t0) // period for s, _ in truth])
    y = np.array([r.position for _, r in truth])
    traj = get_scenario(args.case).reference
    ref = np.array([traj.sample(k / res.rate_hz).position for k in ks])
    e = np.abs(y - ref) * 1e3
    after = ks >= onset
    if not after.any():
        return math.nan, None
    over = np.nonzero(after & (e > args.threshold))[0]
    if over.size == 0:
        return float(e[after].max()), 0.0
    if over[-1] >= len(e) - 1 - int(0.2 * res.rate_hz):  # over it in the last 0.2 s
        return float(e[after].max()), None
    return float(e[after].max()), max(0.0, (ks[over[-1]] + 1 - end) / res.rate_hz)


def _lost_in_bag(res: Any, bag_dir: Path) -> int | None:
    from pneumatic_control.bag.reader import open_bag

    try:
        bag = open_bag(bag_dir)
    except Exception:  # noqa: BLE001
        return None
    ns = res.namespace.rstrip("/")
    return sum(max(0, stats.count - bag.counts.get(f"{ns}/{name}", 0)) for name, stats in res.topics.items())


def table(outcomes: list[Outcome], args: argparse.Namespace) -> str:
    head = ("| fault | valve safe after (samples) | max error (mm) | recovery (s) | lost in the bag |\n"
            "|---|---|---|---|---|\n")
    rows = []
    for o in outcomes:
        safe = "-" if o.safe_after is None else str(o.safe_after)
        err = "-" if math.isnan(o.max_error_mm) else f"{o.max_error_mm:.2f}"
        rec = "never" if o.recovery_s is None else "-" if math.isnan(o.recovery_s) else f"{o.recovery_s:.2f}"
        lost = "?" if o.lost is None else str(o.lost)
        note = f" ({o.note})" if o.note else ""
        rows.append(f"| {o.row.label}{note} | {safe} | {err} | {rec} | {lost} |")
    return head + "\n".join(rows)


def main(argv: list[str] | None = None) -> int:
    keys = [r.key for r in ROWS]
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter,
                                 epilog="rows: " + ", ".join(keys))
    ap.add_argument("--case", default="1")
    ap.add_argument("--controller", default="bsmc", choices=("bsmc", "pid"))
    ap.add_argument("--duration", type=float, default=6.0, help="s of plant time per run (default 6)")
    ap.add_argument("--at", type=float, default=2.0, help="s of plant time of the fault (default 2)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threshold", type=float, default=1.0, help="recovery: |error| under this, mm (default 1)")
    ap.add_argument("--only", default="", help="comma-separated rows (default: all)")
    ap.add_argument("--baseline", type=float, default=10.0, help="s of the bare sleep loop first (default 10)")
    args = ap.parse_args(argv)
    only = [k.strip() for k in args.only.split(",") if k.strip()]
    unknown = [k for k in only if k not in keys]
    if unknown:
        ap.error(f"unknown row(s) {', '.join(unknown)}; rows: {', '.join(keys)}")
    if not 0.5 <= args.at < args.duration - 1.0:
        ap.error("--at must be >= 0.5 s and 1 s before the end of --duration")
    print(f"machine: {machine()}")
    print(f"command: {shlex.join([sys.executable] + sys.argv)}")
    print(f"date: {time.strftime('%Y-%m-%d %H:%M:%S %Z')}")
    if args.baseline > 0:
        b = sleep_baseline(args.baseline)
        print(f"bare 5 ms sleep loop, {args.baseline:g} s: late p50 {b['late_p50_ms']:.3f} ms, p99 "
              f"{b['late_p99_ms']:.3f} ms, max {b['late_max_ms']:.3f} ms; {b['over_2_5_ms']} of {b['wakeups']} "
              f"wake-ups > 2.5 ms late, {b['over_10_ms']} > 10 ms")
    print(f"case {args.case}, {args.controller}, {args.duration:g} s runs, fault at {args.at:g} s; "
          f"recovery: |true error| < {args.threshold:g} mm to the end")
    outcomes = []
    for row in ROWS:
        if only and row.key not in only:
            continue
        t = time.monotonic()
        o = run_row(row, args)
        outcomes.append(o)
        print(f"  {row.key}: done in {time.monotonic() - t:.0f} s", file=sys.stderr, flush=True)
    print(table(outcomes, args))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
