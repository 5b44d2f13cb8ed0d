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
sees them, builds the node, spins it until SIGINT or an external shutdown, and turns bad startup
input (unknown controller, out-of-range gain, malformed params file) into ONE line on stderr and
exit status 2, never a traceback (the Jazzy shutdown pattern: ``rclpy.init()`` returns None).
"""
from __future__ import annotations

import math
import os
import sys
import threading
from dataclasses import dataclass
from typing import Any, Callable, Mapping, Sequence

from pneumatic_control.errors import PneumaticError, UsageError

#: Python type of a parameter value -> rclpy ParameterType constant name.
_TYPE_NAMES = {bool: "PARAMETER_BOOL", int: "PARAMETER_INTEGER", float: "PARAMETER_DOUBLE",
               str: "PARAMETER_STRING"}

#: Exit status of a node that refused its startup input (same as the CLI's usage errors).
EXIT_USAGE = 2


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
    """

    name: str
    default: bool | int | float | str
    description: str
    low: float | None = None
    high: float | None = None
    choices: tuple[str, ...] | None = None
    read_only: bool = True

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
                raise UsageError(f"parameter {s.name} must be a {s.kind.__name__}, got {got!r}") from None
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

def run_node(factory: Callable[..., Any], prog: str, args: Sequence[str] | None = None) -> int:
    """Start one node and spin it until SIGINT / shutdown; the ``main`` of every executable.

    Args:
        factory: builds the node (``factory()``, after ``rclpy.init``), or a list of nodes that
            share this process (the composed graph: one hot loop serves all of them).
        prog: name used in error lines (``plant_node``).
        args: command line (default ``sys.argv``), including ``--ros-args ...``.

    Returns:
        0 after a clean stop, 2 on bad startup input, 1 on another failure of the package.
    """
    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

    argv = list(sys.argv if args is None else args)
    try:
        for path in params_files(argv):
            check_params_file(path)
    except UsageError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr, flush=True)
        return EXIT_USAGE
    _realtime(prog)
    try:
        rclpy.init(args=argv)
    except Exception as exc:  # rcl refused the arguments (RCLError has no public class)
        msg = " ".join(str(exc).split(", at ")[0].split())
        print(f"{prog}: error: {msg}", file=sys.stderr, flush=True)
        return EXIT_USAGE
    try:
        node = factory()
    except (UsageError, ValueError) as exc:  # bad parameters (PlantError is a ValueError)
        print(f"{prog}: error: {exc}", file=sys.stderr, flush=True)
        rclpy.try_shutdown()
        return EXIT_USAGE
    except PneumaticError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr, flush=True)
        rclpy.try_shutdown()
        return 1
    from pneumatic_control.nodes.hotloop import HotGroup, HotLoop

    nodes = list(node) if isinstance(node, (list, tuple)) else [node]
    hot = any(isinstance(e.callback_group, HotGroup) for n in nodes for e in (*n.subscriptions, *n.timers))
    executor = loop = thread = None
    try:
        if not hot and len(nodes) == 1:
            rclpy.spin(node)
        else:  # 200 Hz callbacks in this thread, the rest (parameter services...) in another
            executor = SingleThreadedExecutor()
            for n in nodes:
                executor.add_node(n)
            thread = threading.Thread(target=_spin_quietly, args=(executor,), daemon=True,
                                      name=f"{prog}-executor")
            thread.start()
            loop = HotLoop(nodes)
            loop.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if loop is not None:
            loop.stop()
        if executor is not None:
            executor.shutdown(timeout_sec=1.0)
            thread.join(timeout=1.0)
            if thread.is_alive():  # (seen once: the process then ended with a C++ terminate)
                print(f"[{prog}] warning: the parameter-service executor did not stop within 1 s",
                      file=sys.stderr, flush=True)
        for n in nodes:
            summary = getattr(n, "summary", None)
            label = prog if len(nodes) == 1 else f"{prog}/{n.get_name()}"
            if callable(summary):  # after shutdown the logger cannot reach /rosout: plain stderr
                print(f"[{label}] {summary()}", file=sys.stderr, flush=True)
        if loop is not None:
            loop.close()
        for n in nodes:
            n.destroy_node()
        rclpy.try_shutdown()
    return 0


#: Environment variable: SCHED_FIFO priority (1-99) for the node process, set before rclpy starts
#: its threads (so the DDS threads inherit it). Unset: the normal scheduler.
RT_PRIORITY_ENV = "PNEUMATIC_RT_PRIORITY"


def _realtime(prog: str) -> None:
    text = os.environ.get(RT_PRIORITY_ENV, "").strip()
    if not text:
        return
    try:
        prio = int(text)
        if not 1 <= prio <= 99:
            raise ValueError(f"must be 1..99, got {prio}")
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))
    except (ValueError, OSError) as exc:  # not permitted here: run with the normal scheduler
        print(f"{prog}: warning: {RT_PRIORITY_ENV}={text!r} not applied ({exc}); normal scheduling",
              file=sys.stderr, flush=True)


def _spin_quietly(executor: Any) -> None:
    from rclpy.executors import ExternalShutdownException

    try:
        executor.spin()
    except (ExternalShutdownException, KeyboardInterrupt):
        pass
    except RuntimeError:  # the context shut down while the executor built its wait set
        if executor.context.ok():
            raise
