"""Validated ROS parameters and the common ``main`` of the project's nodes.

Every node declares its parameters through :func:`declare_parameters`, from a table of
:class:`ParamSpec`:

* each parameter gets a ``ParameterDescriptor`` with a description (including the SI unit), a
  ``FloatingPointRange`` / ``IntegerRange`` for numbers, the allowed values of a string in
  ``additional_constraints``, and ``read_only`` for the ones the node cannot change while running;
* one on-set callback is registered *before* anything is declared (it also runs on declaration,
  ros2/demos ``set_parameters_callback.py``): it refuses non-finite numbers, strings outside their
  choices, and whatever the node's own ``check`` refuses, with a reason; rclpy refuses values
  outside the descriptor's range and read-only changes itself. A refused set keeps the old value.
* a ``-p gain:=5`` override (an integer) for a double parameter is taken as ``5.0``, and
  ``-p case:=1`` for a string parameter as ``"1"``, instead of failing with a type error.

:func:`run_node` is the ``main`` of every node: it checks ``--params-file`` files before rclpy
sees them, builds the node, spins it until SIGINT, SIGTERM or an external shutdown, and turns bad
startup input (unknown controller, out-of-range gain, malformed params file) into ONE line on
stderr and exit status 2, never a traceback (the Jazzy shutdown pattern: ``rclpy.init()`` returns
None). Stop signals are taken by :class:`StopSignals`, not by rclpy's handlers, so a node stopped
while it publishes at 200 Hz exits 0 without a traceback (see its docstring).
"""
from __future__ import annotations

import gc
import math
import os
import signal
import sys
import threading
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping, Sequence

from pneumatic_control.errors import PneumaticError, UsageError

#: Python type of a parameter value -> rclpy ParameterType constant name.
_TYPE_NAMES = {bool: "PARAMETER_BOOL", int: "PARAMETER_INTEGER", float: "PARAMETER_DOUBLE",
               str: "PARAMETER_STRING"}

#: Exit status of a node that refused its startup input (same as the CLI's usage errors).
EXIT_USAGE = 2


#: How a refusal names the type a parameter must have.
_KIND_TEXT = {float: "a float", int: "an integer", str: "a string", bool: "a bool"}


@dataclass(frozen=True)
class ParamSpec:
    """One node parameter.

    Attributes:
        name: parameter name (``bsmc.k1`` style dots allowed).
        default: default value; its Python type is the parameter's type (bool, int, float, str).
        description: what it is, including the unit.
        low: smallest allowed value (numbers; inclusive).
        high: largest allowed value (numbers; inclusive).
        choices: allowed values (strings).
        read_only: cannot be changed after the node started (changes are refused).
        validate: extra check of a value (strings: a format), returning a reason to refuse or None.
    """

    name: str
    default: bool | int | float | str
    description: str
    low: float | None = None
    high: float | None = None
    choices: tuple[str, ...] | None = None
    read_only: bool = True
    validate: Callable[[Any], str | None] | None = field(default=None, compare=False)

    @property
    def kind(self) -> type:
        return type(self.default)

    def check(self, value: Any) -> str | None:
        """Reason why ``value`` is not acceptable, or None."""
        if self.kind is float:
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                return f"{self.name} must be a number, got {value!r}"
            if not math.isfinite(value):
                return f"{self.name} must be finite, got {value}"
        if self.kind in (int, float) and not isinstance(value, bool) and isinstance(value, (int, float)):
            if self.low is not None and value < self.low - 1e-9 * abs(self.low):
                return f"{self.name} = {value} is below its range [{self.low:g}, {self.high:g}]"
            if self.high is not None and value > self.high + 1e-9 * abs(self.high):
                return f"{self.name} = {value} is above its range [{self.low:g}, {self.high:g}]"
        if self.choices is not None and value not in self.choices:
            return f"{self.name} = {value!r} is not one of: {', '.join(self.choices)}"
        if self.validate is not None and isinstance(value, self.kind):
            return self.validate(value)
        return None

    def descriptor(self) -> Any:
        """The rclpy ``ParameterDescriptor`` of this parameter."""
        from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                        ParameterType)

        d = ParameterDescriptor(
            name=self.name, type=getattr(ParameterType, _TYPE_NAMES[self.kind]),
            description=self.description, read_only=self.read_only)
        if self.kind is float and self.low is not None and self.high is not None:
            d.floating_point_range = [FloatingPointRange(
                from_value=float(self.low), to_value=float(self.high), step=0.0)]
        elif self.kind is int and self.low is not None and self.high is not None:
            d.integer_range = [IntegerRange(from_value=int(self.low), to_value=int(self.high), step=0)]
        if self.choices is not None:
            d.additional_constraints = "one of: " + ", ".join(self.choices)
        return d


class ParameterTable:
    """The declared parameters of one node, with the on-set validation.

    Args:
        node: the rclpy node.
        check: extra validation of a *proposed* full set of values (``{name: value}``, the current
            values updated with the change); returns a reason to refuse, or None.
    """

    def __init__(self, node: Any, *, check: Callable[[Mapping[str, Any]], str | None] | None = None) -> None:
        self.node = node
        self.specs: dict[str, ParamSpec] = {}
        self.values: dict[str, Any] = {}
        self._check = check
        self._listeners: list[Callable[[Mapping[str, Any]], None]] = []
        # registered BEFORE anything is declared: rclpy runs it for declarations too
        node.add_on_set_parameters_callback(self._on_set)
        node.add_post_set_parameters_callback(self._on_post_set)

    def declare(self, specs: Sequence[ParamSpec]) -> dict[str, Any]:
        """Declare ``specs`` (overrides from ``-p``/``--params-file`` apply); returns their values.

        Raises:
            UsageError: an override is out of range, of the wrong type or refused by the check.
        """
        from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
        from rclpy.parameter import Parameter

        overrides = getattr(self.node, "_parameter_overrides", {})
        for s in specs:
            self.specs[s.name] = s
            # ``-p gain:=5`` is an INTEGER override: take it as 5.0 for a double parameter, and
            # ``-p case:=1`` as "1" for a string one.
            ov = overrides.get(s.name)
            if ov is not None and ov.type_ == Parameter.Type.INTEGER and s.kind in (float, str):
                kind = Parameter.Type.DOUBLE if s.kind is float else Parameter.Type.STRING
                overrides[s.name] = Parameter(s.name, kind, s.kind(ov.value))
            try:
                p = self.node.declare_parameter(s.name, s.default, s.descriptor())
            except InvalidParameterTypeException:
                got = overrides[s.name].value if s.name in overrides else None
                raise UsageError(f"parameter {s.name} must be {_KIND_TEXT.get(s.kind, s.kind.__name__)}, "
                                 f"got {got!r}") from None
            except InvalidParameterValueException as exc:
                reason = str(exc).split("Reason: ", 1)[-1].removesuffix(f": {s.name}")
                raise UsageError(reason if s.name in reason else f"parameter {s.name}: {reason}") from None
            self.values[s.name] = p.value
        return {s.name: self.values[s.name] for s in specs}

    def on_change(self, listener: Callable[[Mapping[str, Any]], None]) -> None:
        """Call ``listener({name: new value})`` after a runtime change was accepted."""
        self._listeners.append(listener)

    def _on_set(self, params: list) -> Any:
        from rcl_interfaces.msg import SetParametersResult

        proposed = dict(self.values)
        for p in params:
            spec = self.specs.get(p.name)
            if spec is None:  # not ours (use_sim_time, ...)
                continue
            reason = spec.check(p.value)
            if reason is not None:
                return SetParametersResult(successful=False, reason=reason)
            proposed[p.name] = p.value
        if self._check is not None and any(p.name in self.specs for p in params):
            reason = self._check(proposed)
            if reason:
                return SetParametersResult(successful=False, reason=reason)
        return SetParametersResult(successful=True)

    def _on_post_set(self, params: list) -> None:
        changed = {}
        for p in params:
            if p.name in self.specs:
                declared = p.name in self.values
                self.values[p.name] = p.value
                if declared:
                    changed[p.name] = p.value
        if changed:
            for fn in self._listeners:
                fn(changed)


def unknown_overrides(node: Any, known: Sequence[str]) -> list[str]:
    """Overrides given to ``node`` that name no declared parameter (typos in a params file)."""
    overrides = getattr(node, "_parameter_overrides", {})
    skip = {"use_sim_time", "start_type_description_service"}
    return sorted(n for n in overrides if n not in known and n not in skip and not n.startswith("qos_overrides."))


#: Parameter of every node (declared by :func:`run_node`): unknown parameters are an error.
STRICT_PARAMETERS = ParamSpec(
    "strict_parameters", False, "refuse to start (exit status 2) on a -p override or params-file "
    "key that the node does not declare, or a params file without a section for the node")


def _check_cpu_affinity(value: str) -> str | None:
    from pneumatic_control.nodes.realtime import check_cpu_affinity

    return check_cpu_affinity(value)


#: Parameter of every node (declared by :func:`run_node`): SCHED_FIFO for the whole process.
RT_PRIORITY = ParamSpec(
    "rt_priority", 0, "SCHED_FIFO priority of every thread of the process, with mlockall (0 = the "
    "normal scheduler; needs root or CAP_SYS_NICE, else one warning and the normal scheduler; the "
    "valve watchdog keeps its higher watchdog_rt_priority; graph_node: the largest of its nodes')",
    low=0, high=99)
#: Parameter of every node (declared by :func:`run_node`): the CPUs of the whole process.
CPU_AFFINITY = ParamSpec(
    "cpu_affinity", "", "CPUs every thread of the process runs on, e.g. '0', '0,1', '0-1' ('' = all; "
    "a CPU not present is refused; graph_node: the union of its nodes')", validate=_check_cpu_affinity)
#: The parameters :func:`run_node` declares on every node (not the node classes themselves).
PROCESS_PARAMETERS = (STRICT_PARAMETERS, RT_PRIORITY, CPU_AFFINITY)


def nearest(name: str, candidates: Sequence[str]) -> str | None:
    """The closest of ``candidates`` to ``name`` (a typo's likely meaning), or None."""
    import difflib

    got = difflib.get_close_matches(name, list(candidates), n=1, cutoff=0.6)
    if got:
        return got[0]
    tail = [c for c in candidates if c.rsplit(".", 1)[-1] == name.rsplit(".", 1)[-1]]
    return tail[0] if tail else None


def section_matches(pattern: str, fqn: str) -> bool:
    """True when the params-file section ``pattern`` (``/**``, ``/**/plant_node``, ``/cyl_a/*``,
    ``plant_node``) applies to the node whose fully qualified name is ``fqn`` (rcl's rules: ``*``
    is one name token, ``**`` any number of them)."""
    import re

    pat = pattern if pattern.startswith("/") else "/" + pattern
    rx = "".join("(/[^/]+)*" if tok == "**" else "/[^/]+" if tok == "*" else "/" + re.escape(tok)
                 for tok in pat.strip("/").split("/") if tok)
    return re.fullmatch(rx or "/", fqn) is not None


def params_file_sections(path: str) -> list[str]:
    """The node sections (keys that hold ``ros__parameters``) of a checked params file."""
    import yaml

    with open(path, encoding="utf-8") as f:
        doc = yaml.safe_load(f)
    out: list[str] = []

    def walk(d: Mapping[str, Any], where: str) -> None:
        for k, v in d.items():
            if k == "ros__parameters":
                out.append("/" + where.rstrip("/"))
            elif isinstance(v, dict):
                walk(v, f"{where}{str(k).strip('/')}/")

    walk(doc, "")
    return out


def parameter_problems(nodes: Any, argv: Sequence[str]) -> list[str]:
    """One line per startup typo of the node(s) of one process: an override that no node
    declares (with the nearest declared name), a params file with no section for any of them.
    A node's ``inactive_parameters`` are names it knows but does not use in its current
    configuration (the other controller's gains): not typos."""
    nodes = list(nodes) if isinstance(nodes, (list, tuple)) else [nodes]
    declared = [name for n in nodes for name in getattr(n, "_parameters", {})]
    known = {*declared, *(name for n in nodes for name in getattr(n, "inactive_parameters", ()))}
    where = nodes[0].get_fully_qualified_name() if len(nodes) == 1 else \
        "any of " + ", ".join(n.get_fully_qualified_name() for n in nodes)
    problems = []
    for name in sorted({u for n in nodes for u in unknown_overrides(n, sorted(known))}):
        near = nearest(name, declared)
        problems.append(f"parameter {name!r} is not a parameter of {where}"
                        + (f" (did you mean {near!r}?)" if near else ""))
    for path in params_files(argv):
        sections = params_file_sections(path)
        fqns = [n.get_fully_qualified_name() for n in nodes]
        if not any(section_matches(sec, fqn) for sec in sections for fqn in fqns):
            near = nearest(fqns[0], sections) or nearest(
                fqns[0].rsplit("/", 1)[-1], [x.rsplit("/", 1)[-1] for x in sections])
            problems.append(f"params file {path} has no section for {where} (sections: "
                            f"{', '.join(sections)})" + (f"; did you mean {near!r}?" if near else ""))
    return problems


# --- params files ------------------------------------------------------------------------

def params_files(argv: Sequence[str]) -> list[str]:
    """The ``--params-file PATH`` arguments inside the ``--ros-args`` sections of ``argv``."""
    out, in_ros = [], False
    it = iter(range(len(argv)))
    for i in it:
        a = argv[i]
        if a == "--ros-args":
            in_ros = True
        elif a == "--":
            in_ros = False
        elif in_ros and a == "--params-file":
            if i + 1 >= len(argv):
                raise UsageError("--params-file needs a path")
            out.append(argv[i + 1])
            next(it, None)
    return out


def check_params_file(path: str) -> None:
    """Refuse a params file rcl would fail on, with a one-line reason.

    The layout is ``NODE_NAME_OR_PATTERN: {ros__parameters: {name: value, ...}}`` (nested
    dictionaries under ``ros__parameters`` become dotted names).

    Raises:
        UsageError: the file is missing, not YAML or not laid out as above.
    """
    import yaml

    if not os.path.isfile(path):
        raise UsageError(f"params file {path}: no such file")
    try:
        with open(path, encoding="utf-8") as f:
            doc = yaml.safe_load(f)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark is not None else ""
        problem = getattr(exc, "problem", None) or type(exc).__name__
        raise UsageError(f"params file {path}: not valid YAML{where}: {problem}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise UsageError(f"params file {path}: cannot read: {exc}") from None
    if not isinstance(doc, dict) or not doc:
        raise UsageError(f"params file {path}: expected 'NODE: {{ros__parameters: {{...}}}}' at the top")

    def walk(d: Mapping[str, Any], where: str) -> None:
        for k, v in d.items():
            if k == "ros__parameters":
                if not isinstance(v, dict):
                    raise UsageError(f"params file {path}: {where}ros__parameters must be a mapping")
                _check_values(v, f"{where}ros__parameters.")
            elif isinstance(v, dict):
                walk(v, f"{where}{k}.")
            else:
                raise UsageError(f"params file {path}: {where}{k}: a value outside ros__parameters")

    def _check_values(d: Mapping[str, Any], where: str) -> None:
        for k, v in d.items():
            if isinstance(v, dict):
                _check_values(v, f"{where}{k}.")
            elif isinstance(v, list):
                kinds = {type(x) for x in v}
                if len(kinds) > 1 or (kinds and not kinds <= {bool, int, float, str}):
                    raise UsageError(f"params file {path}: {where}{k}: a list must hold one scalar type")
            elif v is None or not isinstance(v, (bool, int, float, str)):
                raise UsageError(f"params file {path}: {where}{k}: no value")

    walk(doc, "")


# --- main ---------------------------------------------------------------------------------

class StopSignals:
    """SIGINT and SIGTERM as an orderly stop request (instead of rclpy's handlers).

    rclpy's handlers shut the context down from a thread of their own, at any moment: a 200 Hz
    loop inside a ``publish`` then raises ``RCLError: publisher's context is invalid`` (and SIGINT
    also raises ``KeyboardInterrupt`` wherever the main thread is). Here a signal only sets a flag
    and calls the registered wake-ups (:meth:`on_stop`, e.g. ``HotLoop.stop``); the loops finish
    the callback they are in and return, and the node is torn down in order with the context
    still valid. Python runs the handler in the main thread between two bytecodes, so it may
    trigger guard conditions. ``rclpy.init`` must get ``signal_handler_options=NO``.
    """

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self) -> None:
        self.received: int | None = None  #: the first signal number received
        self._callbacks: list[Callable[[], None]] = []
        self._old: dict[int, Any] = {}

    @property
    def requested(self) -> bool:
        return self.received is not None

    def install(self) -> "StopSignals":
        for sig in self.SIGNALS:
            self._old[sig] = signal.signal(sig, self._on_signal)
        return self

    def restore(self) -> None:
        for sig, old in self._old.items():
            signal.signal(sig, old)
        self._old.clear()

    def on_stop(self, callback: Callable[[], None]) -> None:
        """Call ``callback()`` when a stop is requested (at once if it already was)."""
        self._callbacks.append(callback)
        if self.requested:
            callback()

    def _on_signal(self, signum: int, frame: Any) -> None:
        self.received = self.received or signum
        for cb in self._callbacks:
            cb()


def run_node(factory: Callable[..., Any], prog: str, args: Sequence[str] | None = None) -> int:
    """Start one node and spin it until SIGINT / SIGTERM / shutdown; the ``main`` of every executable.

    Args:
        factory: builds the node (``factory()``, after ``rclpy.init``), or a list of nodes that
            share this process (the composed graph: one hot loop serves all of them).
        prog: name used in error lines (``plant_node``).
        args: command line (default ``sys.argv``), including ``--ros-args ...``.

    When spinning ends, each node's ``stopped()`` (if it has one) runs, then its ``summary()``
    line (if any) is printed.

    Returns:
        0 after a clean stop (also when a stop signal came during start-up), 2 on bad startup
        input (also unknown parameters with ``strict_parameters``), 1 on another failure of the
        package.
    """
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    argv = list(sys.argv if args is None else args)
    stop = StopSignals().install()
    try:
        for path in params_files(argv):
            check_params_file(path)
    except UsageError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr, flush=True)
        return EXIT_USAGE
    _retired_env(prog)
    try:
        rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
    except Exception as exc:  # rcl refused the arguments (RCLError has no public class)
        msg = " ".join(str(exc).split(", at ")[0].split())
        print(f"{prog}: error: {msg}", file=sys.stderr, flush=True)
        return EXIT_USAGE
    from pneumatic_control.nodes import profiling

    prof = profiling.install()  # (PNEUMATIC_PROFILE set: the 200 Hz path timed, bench_profile.py)
    try:
        built = factory()
    except (UsageError, ValueError) as exc:  # bad parameters (PlantError is a ValueError)
        print(f"{prog}: error: {exc}", file=sys.stderr, flush=True)
        rclpy.try_shutdown()
        return EXIT_USAGE
    except PneumaticError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr, flush=True)
        rclpy.try_shutdown()
        return 1
    nodes = list(built) if isinstance(built, (list, tuple)) else [built]
    _warm_logging()
    try:
        values = _declare_process_parameters(nodes)
        refused = _startup_typos(nodes, prog, argv, strict=any(v["strict_parameters"] for v in values))
    except UsageError as exc:  # (strict_parameters, rt_priority or cpu_affinity malformed)
        print(f"{prog}: error: {exc}", file=sys.stderr, flush=True)
        refused = True
    if not refused:
        _realtime(nodes, prog, values)
    if refused:
        nodes[0].context.try_shutdown()
        for n in nodes:
            n.destroy_node()
        return EXIT_USAGE
    gc.freeze()  # (the start-up's objects, imports and nodes, out of the collector: a full
    try:  # collection over them is a stall of tens of ms in the 200 Hz loop)
        if not stop.requested:
            spin_node(nodes, prog, stop, profiler=prof)
    finally:
        if prof is not None:
            profiling.write(prof, prog, executor_cpu_s=prof.executor_cpu_s)
        for n in nodes:  # (e.g. the plant: valve to its safe state, watchdog disarmed)
            stopped = getattr(n, "stopped", None)
            if callable(stopped):
                stopped()
        for n in nodes:
            summary = getattr(n, "summary", None)
            label = prog if len(nodes) == 1 else f"{prog}/{n.get_name()}"
            if callable(summary):  # after shutdown the logger cannot reach /rosout: plain stderr
                print(f"[{label}] {summary()}", file=sys.stderr, flush=True)
        # the context first, then the nodes (the order rclpy's own handlers give: faster than
        # destroying every entity on a live context). The stop handlers stay: a second signal
        # during the teardown is the same request, not a kill.
        context = nodes[0].context

        def teardown() -> None:
            context.try_shutdown()
            for n in nodes:
                n.destroy_node()
            context.destroy()  # the DDS participant goes now, while a stop signal is still ours

        bounded_teardown(prog, teardown)
    return 0


#: s the ROS teardown of a stopped node may take before the process ends without it
TEARDOWN_LIMIT_S = 10.0


def bounded_teardown(prog: str, teardown: Callable[[], None], *, limit: float = TEARDOWN_LIMIT_S) -> None:
    """Run ``teardown`` (the context's shutdown, the nodes', the DDS participant's destruction)
    within ``limit`` s, or end the process with status 0.

    By then the node has stopped: its valve is safe and its summary written. What is left is the
    middleware's clean-up, which on a loaded machine has been seen to hang (rarely, inside
    ``rcl_node_fini`` called from rclpy's ``destroy_node``, holding the interpreter's lock); a
    supervisor would SIGKILL the node for it. So the teardown runs in a thread. Past ``limit``
    s: if the interpreter is free, a warning line and every thread's stack go to stderr and the
    process exits at once; if the hung call holds the interpreter's lock, faulthandler's own
    thread writes the stacks (its ``Timeout`` header) after ``limit + 1`` s and a timer of the C
    library (no interpreter needed) ends the process with status 0 after ``limit + 2`` s (where
    that timer cannot be made, faulthandler ends it with status 1).
    """
    import faulthandler

    done = threading.Event()
    failed: list[BaseException] = []

    def run() -> None:
        try:
            teardown()
        except BaseException as exc:  # noqa: BLE001 - re-raised in the caller's thread
            failed.append(exc)
        finally:
            done.set()

    timer = _exit_timer(limit + 2.0)
    faulthandler.dump_traceback_later(limit + 1.0, exit=timer is None)
    try:
        threading.Thread(target=run, name=f"{prog}-teardown", daemon=True).start()
        if not done.wait(limit):
            print(f"[{prog}] warning: the ROS teardown did not finish within {limit:g} s; the stacks "
                  f"of its threads follow, then the process exits (status 0: the node had stopped)",
                  file=sys.stderr, flush=True)
            faulthandler.dump_traceback(file=sys.stderr, all_threads=True)
            sys.stderr.flush()
            os._exit(0)
    finally:
        faulthandler.cancel_dump_traceback_later()
        if timer is not None:
            timer()
    if failed:
        raise failed[0]


def _exit_timer(after: float) -> Callable[[], None] | None:
    """A POSIX timer that calls the C library's ``_exit(0)`` on a thread of its own after ``after``
    s (``timer_create`` with ``SIGEV_THREAD``: it needs no interpreter lock); returns the function
    that cancels it, or None where it cannot be made (not glibc on Linux x86_64/aarch64)."""
    import ctypes
    import ctypes.util

    if not sys.platform.startswith("linux"):
        return None
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        exit_fn = ctypes.cast(libc._exit, ctypes.c_void_p).value

        class SigEvent(ctypes.Structure):  # struct sigevent (glibc, 64-bit): 64 bytes
            _fields_ = [("sigev_value", ctypes.c_void_p), ("sigev_signo", ctypes.c_int),
                        ("sigev_notify", ctypes.c_int), ("sigev_notify_function", ctypes.c_void_p),
                        ("sigev_notify_attributes", ctypes.c_void_p), ("_pad", ctypes.c_int * 8)]

        class TimeSpec(ctypes.Structure):
            _fields_ = [("tv_sec", ctypes.c_long), ("tv_nsec", ctypes.c_long)]

        class ITimerSpec(ctypes.Structure):
            _fields_ = [("it_interval", TimeSpec), ("it_value", TimeSpec)]

        if ctypes.sizeof(SigEvent) != 64 or ctypes.sizeof(ctypes.c_void_p) != 8:
            return None
        ev = SigEvent(sigev_value=None, sigev_notify=2, sigev_notify_function=exit_fn)  # SIGEV_THREAD
        tid = ctypes.c_void_p()
        if libc.timer_create(1, ctypes.byref(ev), ctypes.byref(tid)) != 0:  # CLOCK_MONOTONIC
            return None
        whole = int(after)
        spec = ITimerSpec(TimeSpec(0, 0), TimeSpec(whole, int((after - whole) * 1e9)))
        if libc.timer_settime(tid, 0, ctypes.byref(spec), None) != 0:
            libc.timer_delete(tid)
            return None
    except (OSError, AttributeError, ValueError):
        return None
    return lambda: libc.timer_delete(tid)


def _warm_logging() -> None:
    """rclpy's logger finds its caller's source line (``inspect.getframeinfo``): its first call
    in a process scans every loaded module (``inspect.getmodule``), 40-56 ms here with numba and
    numpy loaded. Done now, not in the first log call of a running loop (the plant's "starting"
    line sat between the stamp of sample 0 and its publish: sample 0 went out 40 ms late)."""
    import inspect

    inspect.getframeinfo(inspect.currentframe())


def _declare_process_parameters(nodes: Sequence[Any]) -> list[dict[str, Any]]:
    """Declare :data:`PROCESS_PARAMETERS` on every node; their values, one dict per node.

    Raises:
        UsageError: a value is out of range or malformed.
    """
    out = []
    for n in nodes:
        table = getattr(n, "params", None)
        table = table if isinstance(table, ParameterTable) else ParameterTable(n)
        out.append(table.declare(PROCESS_PARAMETERS))
    return out


def _startup_typos(nodes: Sequence[Any], prog: str, argv: Sequence[str], *, strict: bool) -> bool:
    """Print one line per :func:`parameter_problems`; True if ``strict`` (``strict_parameters``)
    makes them an error."""
    problems = parameter_problems(nodes, argv)
    for line in problems:
        print(f"{prog}: {'error' if strict else 'warning'}: {line}", file=sys.stderr, flush=True)
    return bool(problems) and strict


def spin_node(nodes: Any, prog: str, stop: StopSignals, *, profiler: Any = None) -> None:
    """Spin ``nodes`` (one node or the nodes of one process) until ``stop`` is requested or their
    context shuts down: their hot entities (:class:`~pneumatic_control.nodes.hotloop.HotGroup`)
    in this thread by one ``HotLoop``, the rest (parameter services, ...) by a
    ``SingleThreadedExecutor`` (in a background thread when there are hot entities)."""
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

    from pneumatic_control.nodes.hotloop import HotGroup, HotLoop

    nodes = list(nodes) if isinstance(nodes, (list, tuple)) else [nodes]
    hot = any(isinstance(e.callback_group, HotGroup) for n in nodes for e in (*n.subscriptions, *n.timers))
    executor = SingleThreadedExecutor(context=nodes[0].context)
    for n in nodes:
        executor.add_node(n)
    if not hot:
        stop.on_stop(executor.wake)
        try:
            while not stop.requested and nodes[0].context.ok():
                executor.spin_once(timeout_sec=0.1)
        except ExternalShutdownException:
            pass
        finally:
            executor.shutdown(timeout_sec=1.0)
        return
    loop = HotLoop(nodes, profiler=profiler)  # (first: it takes /clock away from the executor)
    done = threading.Event()
    thread = threading.Thread(target=_spin_quietly, args=(executor, done, profiler), daemon=True,
                              name=f"{prog}-executor")
    thread.start()
    stop.on_stop(loop.stop)
    try:
        loop.spin()
    finally:
        loop.stop()
        # stop the executor's thread first, then shut the executor down: rclpy 7.1.6's
        # Executor.shutdown does not wait for a spinning thread and destroys its guard condition
        # under it (AttributeError in that thread)
        done.set()
        executor.wake()
        thread.join(timeout=2.0)
        if thread.is_alive():  # (seen once: the process then ended with a C++ terminate)
            print(f"[{prog}] warning: the parameter-service executor did not stop within 2 s",
                  file=sys.stderr, flush=True)
        else:
            executor.shutdown(timeout_sec=0.0)
        loop.close()


def exit_process(code: int) -> None:
    """End the process with ``code`` after :func:`run_node` returned (the nodes' ``__main__``).

    The ROS side is torn down already; what is left is the interpreter's finalization, 0.7-3 s
    here (numpy, numba's LLVM), during which Python has put the default signal actions back: a
    SIGTERM from a supervisor that lost patience would then kill a node that stopped cleanly. So
    stop signals are ignored from here on, the ``atexit`` hooks run (rcl's log files are
    flushed), and the process exits at once.
    """
    for sig in StopSignals.SIGNALS:
        signal.signal(sig, signal.SIG_IGN)
    try:
        import atexit

        atexit._run_exitfuncs()
    finally:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(int(code))


#: The environment variable that set a SCHED_FIFO priority before the ``rt_priority`` parameter;
#: no longer read (a node given it says so).
RETIRED_RT_PRIORITY_ENV = "PNEUMATIC_RT_PRIORITY"


def _retired_env(prog: str) -> None:
    if os.environ.get(RETIRED_RT_PRIORITY_ENV, "").strip():
        print(f"{prog}: warning: {RETIRED_RT_PRIORITY_ENV} is no longer read; use "
              f"--ros-args -p rt_priority:=N", file=sys.stderr, flush=True)


def process_realtime(values: Sequence[Mapping[str, Any]]) -> tuple[int, frozenset[int] | None, str | None]:
    """The one ``rt_priority`` and CPU set of a process from its nodes' values: the largest
    priority and the union of the CPU lists (a node with '' = all CPUs: all); plus a note when the
    nodes disagree, or None."""
    from pneumatic_control.nodes.realtime import format_cpus, parse_cpu_list

    prios = [int(v["rt_priority"]) for v in values]
    lists = [str(v["cpu_affinity"]).strip() for v in values]
    cpus = None if not all(lists) else frozenset().union(*(parse_cpu_list(t) for t in lists))
    notes = []
    if len(set(prios)) > 1:
        notes.append(f"rt_priority differs between the nodes ({', '.join(map(str, prios))}): the "
                     f"process takes the largest, {max(prios)}")
    if len(set(lists)) > 1:
        notes.append(f"cpu_affinity differs between the nodes: the process takes their union, "
                     f"{'all CPUs' if cpus is None else format_cpus(cpus)}")
    return max(prios, default=0), cpus, "; ".join(notes) or None


def _realtime(nodes: Sequence[Any], prog: str, values: Sequence[Mapping[str, Any]]) -> None:
    """Apply the process's ``rt_priority`` / ``cpu_affinity`` to every thread (after the nodes are
    built, before they spin); one warning line for what the OS refused, one for a valve watchdog
    whose priority is not above the loop's."""
    from pneumatic_control.nodes.realtime import apply_realtime, format_cpus, thread_ids

    priority, cpus, note = process_realtime(values)
    if note:
        print(f"{prog}: {note}", file=sys.stderr, flush=True)
    if priority == 0 and cpus is None:
        return
    res = apply_realtime(priority=priority, cpus=cpus)
    warning = res.warning()
    if warning:
        print(f"{prog}: warning: {warning}", file=sys.stderr, flush=True)
    watchdog = [n.get_parameter("watchdog_rt_priority").value for n in nodes
                if n.has_parameter("watchdog_rt_priority")]
    if res.fifo and any(w <= priority for w in watchdog):
        print(f"{prog}: warning: rt_priority {priority} >= watchdog_rt_priority {min(watchdog)}: the "
              f"valve's watchdog does not preempt the loop it guards; give watchdog_rt_priority a "
              f"larger value", file=sys.stderr, flush=True)
    if res.fifo or res.cpus is not None:
        what = [f"SCHED_FIFO {priority}" + (" with mlockall" if res.locked else "")] if res.fifo else []
        what += [f"CPUs {format_cpus(res.cpus)}"] if res.cpus is not None else []
        kept = f" (kept higher: {', '.join(f'TID {t} at {p}' for t, p in res.kept.items())})" if res.kept else ""
        print(f"[{prog}] real-time: {', '.join(what)} on {len(thread_ids())} threads{kept}",
              file=sys.stderr, flush=True)


def _spin_quietly(executor: Any, done: threading.Event, profiler: Any = None) -> None:
    from rclpy.executors import ExternalShutdownException

    start = time.thread_time_ns()
    try:
        while not done.is_set() and executor.context.ok():  # (woken to stop: spin_node wakes it;
            executor.spin_once(timeout_sec=1.0)  # each wake-up builds a wait set of ~100 entities)
    except (ExternalShutdownException, KeyboardInterrupt):
        pass
    except RuntimeError:  # the context shut down while the executor built its wait set
        if executor.context.ok():
            raise
    finally:
        if profiler is not None:
            profiler.executor_cpu_s = (time.thread_time_ns() - start) / 1e9
