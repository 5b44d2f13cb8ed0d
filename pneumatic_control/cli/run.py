"""``pneumatic run``: the ROS 2 graph, headless, for one case (:func:`pneumatic_control.harness.run_graph`)."""
from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

from pneumatic_control.errors import UsageError
from pneumatic_control.cli.sim import _positive_float as _positive


def _fmt(v: float, spec: str = ".3f") -> str:
    return "nan" if v is None or not math.isfinite(v) else format(v, spec)


def timing_table(t: dict[str, float]) -> str:
    """The loop-timing summary as aligned lines, every number with its unit."""
    rows = [
        ("measurement rate", f"{_fmt(t.get('rate_hz', math.nan), '.2f')} Hz "
                             f"(nominal {_fmt(t.get('nominal_rate_hz', math.nan), 'g')} Hz)"),
        ("command latency p50 / p99 / max",
         f"{_fmt(t.get('latency_p50_ms', math.nan))} / {_fmt(t.get('latency_p99_ms', math.nan))} / "
         f"{_fmt(t.get('latency_max_ms', math.nan))} ms"),
        ("late commands (missed next tick)",
         f"{int(t.get('late_commands', 0))} of {int(t.get('timing_rows', 0))} "
         f"({100.0 * t.get('late_fraction', math.nan):.3f} %), {int(t.get('lost_commands', 0))} never came"),
        ("timer period std / p99 / max",
         f"{_fmt(t.get('period_std_ms', math.nan))} / {_fmt(t.get('period_p99_ms', math.nan))} / "
         f"{_fmt(t.get('period_max_ms', math.nan))} ms"),
        ("timer jitter p99 |period - Ts|", f"{_fmt(t.get('jitter_p99_ms', math.nan))} ms"),
        ("stalls (period > 2 Ts)", f"{int(t.get('stalls', 0))}, "
                                   f"{int(t.get('catch_up_samples', 0))} samples caught up"),
        ("missing measurements", f"{int(t.get('missing_samples', 0))} of {int(t.get('measurements', 0))}"),
    ]
    w = max(len(a) for a, _ in rows)
    return "\n".join(f"  {a:<{w}}  {b}" for a, b in rows)


def cmd_run(args: argparse.Namespace) -> int:
    from pneumatic_control.cli.sim import metrics_table
    from pneumatic_control.harness import run_graph
    from pneumatic_control.core.scenarios import get_scenario

    sc = get_scenario(args.case)
    if not (args.duration > 0 and math.isfinite(args.duration)):
        raise UsageError(f"--duration must be > 0 s, got {args.duration}")
    if args.record is not None and Path(args.record).exists() and not args.force:
        raise UsageError(f"{args.record} exists; use --force to replace it")
    params: dict[str, dict] = {"plant_node": {"catch_up": args.catch_up}}
    if args.fault:
        params["plant_node"]["faults"] = ";".join(str(f) for f in args.fault)
    if args.model_file is not None:
        from pneumatic_control.core.model_file import load_model_file

        load_model_file(args.model_file)  # one line here rather than from a node
        path = str(args.model_file.resolve())
        params.update(eso_node={"model_file": path}, controller_node={"model_file": path})
    if not args.measured_supply:
        for node in ("eso_node", "controller_node"):
            params.setdefault(node, {})["measured_supply"] = False
    for node in ("eso_node", "controller_node"):  # (both ways: the nodes' default is the same)
        params.setdefault(node, {}).update(adaptation=bool(args.adaptation),
                                           friction_adaptation=bool(args.friction_adaptation),
                                           valve_law_selection=bool(args.law_selection))
    res = run_graph(sc.name, args.controller or sc.controller, duration=args.duration, seed=args.seed,
                    preset=args.preset, rate_hz=args.rate, namespace=args.namespace,
                    domain_id=args.domain_id, record_dir=args.record, record_force=args.force,
                    lockstep=args.lockstep, composed=args.composed, params=params,
                    rt_priority=args.rt_priority, cpu_affinity=args.cpu_affinity)
    if args.json:
        print(json.dumps(res.to_dict(), indent=2, default=str))
        return 0 if res.clean_stop else 1
    print(f"case {sc.name}: {sc.title}")
    clock = (f"lockstep on sim time: {res.duration:g} s of plant time in {res.loop_s:.2f} s of loop "
             f"time ({res.duration / res.loop_s:.1f}x real time)" if res.lockstep else "real time")
    layout = "composed: one graph_node process" if res.composed else "four node processes"
    print(f"controller {res.controller}, preset {res.preset}, seed {res.seed}; {res.duration:g} s at "
          f"{res.rate_hz:g} Hz over ROS 2 (namespace {res.namespace}, ROS_DOMAIN_ID {res.domain_id}, "
          f"localhost only); {layout}; {clock}; {res.wall_s:.1f} s wall")
    if args.fault:
        print("faults: " + ", ".join(str(f) for f in args.fault) + " (s of plant time; docs/RELIABILITY.md)")
    print(f"tracking ({int(len(res.arrays['t']))} samples)")
    print(metrics_table(res.metrics))
    print("loop timing")
    print(timing_table(res.timing))
    if res.cpu:
        per = ", ".join(f"{k} {v:.1f} %" for k, v in res.cpu.items() if k != "recorder")
        print(f"  CPU (% of one core, during the run)  {res.cpu_percent:.1f} % ({per})")
    for line in res.overload:  # (the plant's ERROR on /diagnostics, and when it ended)
        print(f"plant: {line}")
    stops = ", ".join(f"{n.name} {n.stop_s:.2f} s ({n.signal}, status {n.returncode}"
                      f"{', TRACEBACK' if n.traceback else ''})" for n in res.nodes)
    print(f"stopped: {stops}")
    if res.bag:
        print(f"bag: {res.bag}")
    if not res.clean_stop:
        print("pneumatic run: warning: not every node stopped cleanly on SIGINT; logs: "
              + ", ".join(n.log for n in res.nodes if n.signal != 'SIGINT' or n.traceback or n.returncode),
              file=sys.stderr)
        return 1
    return 0


def _domain(text: str) -> int:
    from pneumatic_control.nodes.env import DOMAIN_RANGE

    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if not 0 <= v <= 232:
        raise argparse.ArgumentTypeError(f"must be in 0..232 (default: random in {DOMAIN_RANGE}), got {v}")
    return v


def _fault(text: str):
    from pneumatic_sim.nodes.faults import FaultError, parse_fault

    try:
        return parse_fault(text)
    except FaultError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def rt_priority_arg(text: str) -> int:
    """argparse type of ``--rt-priority``: an integer in 0..99 (the nodes' ``rt_priority``)."""
    from pneumatic_control.nodes.params import RT_PRIORITY

    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    reason = RT_PRIORITY.check(v)
    if reason:
        raise argparse.ArgumentTypeError(f"must be in 0..99 (0 = normal scheduler), got {v}")
    return v


def cpu_affinity_arg(text: str) -> str:
    """argparse type of ``--cpu-affinity``: a CPU list of this machine (the nodes' ``cpu_affinity``)."""
    from pneumatic_control.nodes.realtime import check_cpu_affinity

    reason = check_cpu_affinity(text)
    if reason:
        raise argparse.ArgumentTypeError(reason.removeprefix("cpu_affinity "))
    return text.strip()


def add_realtime_arguments(p: argparse.ArgumentParser) -> None:
    """``--rt-priority N`` and ``--cpu-affinity LIST`` (``pneumatic run``, bench/bench_loop.py)."""
    p.add_argument("--rt-priority", type=rt_priority_arg, default=0, metavar="N",
                   help="SCHED_FIFO priority 1-99 of every thread of the node processes, with "
                        "mlockall (their rt_priority parameter; 0 = the normal scheduler, default). "
                        "Needs root or CAP_SYS_NICE: without, each node warns once and runs normally. "
                        "The valve watchdog keeps its own priority (20) above it")
    p.add_argument("--cpu-affinity", type=cpu_affinity_arg, default="", metavar="LIST",
                   help="CPUs the node processes run on, e.g. 0, 0,1 or 0-1 (their cpu_affinity "
                        "parameter; default: all CPUs)")


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``pneumatic run``."""
    import textwrap

    from pneumatic_control.core.controllers import CONTROLLER_NAMES
    from pneumatic_sim.nodes.faults import describe

    p = sub.add_parser(
        "run", help="run a case over ROS 2 (plant, ESO, controller, reference: composed or as processes)",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description=textwrap.fill(
            "Start the node graph headless (all four nodes in one graph_node process, or with "
            "--separate one process per node, as `ros2 run` would), run one case, stop every node with SIGINT and print the "
            "tracking metrics of `pneumatic simulate` plus the loop timing. DDS stays on this host "
            "(ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST) on a ROS_DOMAIN_ID of its own.", 88),
        epilog="fault kinds (--fault KIND@TIME[:ARGS], TIME in s of plant time):\n" + describe())
    p.add_argument("--case", default="1", help="sim, 1, 2, 3, 4 or ident (default 1)")
    p.add_argument("--controller", default=None, choices=CONTROLLER_NAMES,
                   help="control law (default: the case's: bsmc, or pid for case ident)")
    p.add_argument("--preset", default=None, help="gain preset (default: the case's)")
    p.add_argument("--duration", type=_positive, default=20.0, metavar="S",
                   help="s of plant time (default 20 s)")
    p.add_argument("--seed", type=int, default=0, help="pressure-noise seed (default 0)")
    p.add_argument("--rate", type=_positive, default=200.0, metavar="HZ", help="sample rate (default 200 Hz)")
    p.add_argument("--namespace", default="/", help="namespace of the graph (default /)")
    p.add_argument("--domain-id", type=_domain, default=None, metavar="N",
                   help="ROS_DOMAIN_ID of the run (default: a random free-looking one)")
    p.add_argument("--record", type=Path, default=None, metavar="OUT_DIR",
                   help="also record every topic into this rosbag2 (MCAP) directory")
    p.add_argument("--force", action="store_true", help="replace an existing --record directory")
    from pneumatic_control.cli.sim import add_adaptation_argument, add_measured_supply_argument, add_model_file_argument

    add_model_file_argument(p)
    add_measured_supply_argument(p)
    add_adaptation_argument(p)
    p.add_argument("--catch-up", choices=("lockstep", "hold"), default="lockstep",
                   help="the simulated plant after its own late tick: lockstep (each missed sample "
                        "waits for the previous one's command; default) or hold (all at once with "
                        "the held command); docs/ROS.md")
    p.add_argument("--lockstep", action="store_true",
                   help="run on simulated time, as fast as the loop allows: the plant publishes "
                        "/clock and computes each sample once the previous one's command is in, the "
                        "other nodes run on use_sim_time; the result equals `pneumatic simulate` "
                        "(same case and seed)")
    layout = p.add_mutually_exclusive_group()
    layout.add_argument("--composed", dest="composed", action="store_true", default=True,
                        help="the four nodes in one graph_node process, handing samples to each other "
                             "inside it (default: a third of the CPU of four processes, and it keeps "
                             "200 Hz beside a recorder and topic listeners; docs/ROS.md)")
    layout.add_argument("--separate", dest="composed", action="store_false",
                        help="one process per node, as four `ros2 run` would start them (same nodes, "
                             "parameters and topics over DDS)")
    p.add_argument("--fault", type=_fault, action="append", default=[], metavar="KIND@TIME[:ARGS]",
                   help="inject a fault into the plant (repeatable), e.g. supply_pressure@5:3e6, "
                        "load@5:200, encoder_dropout@5:200 (kinds below)")
    add_realtime_arguments(p)
    p.add_argument("--json", action="store_true", help="print exact figures as JSON")
    p.set_defaults(func=cmd_run)
