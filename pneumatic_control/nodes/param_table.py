"""The parameter table of docs/ROS.md, read from the nodes themselves.

Each node is built in-process (its own rclpy context, no spinning) for every case and both
controllers, and asked for its parameters through the ROS API (``list_parameters``,
``describe_parameters``, ``get_parameters``): what ``ros2 param describe`` would show. So the table
cannot drift from the declarations: ``make docs`` writes it into docs/ROS.md and
``test/test_docs.py`` checks it is there.

    python -m pneumatic_control.nodes.param_table      # print the table
"""
from __future__ import annotations

import importlib
import math
from dataclasses import dataclass
from typing import Any

#: node name -> (module, class) of the graph's four executables and the ros2_control bridge.
NODE_CLASSES = {
    "plant_node": ("pneumatic_sim.nodes.plant_node", "PlantNode"),
    "eso_node": ("pneumatic_control.nodes.eso_node", "EsoNode"),
    "reference_node": ("pneumatic_control.nodes.reference_node", "ReferenceNode"),
    "controller_node": ("pneumatic_control.nodes.controller_node", "ControllerNode"),
    "ros2_control_bridge": ("pneumatic_control.nodes.ros2_control_bridge", "Ros2ControlBridge"),
}
#: rclpy's own parameters, declared on every node (not ours to document here).
RCLPY_PARAMETERS = frozenset({"use_sim_time", "start_type_description_service"})
#: The case whose values the "default" column shows.
SHOWN_CASE = "1"
_TYPES = {1: "bool", 2: "integer", 3: "double", 4: "string"}


@dataclass(frozen=True)
class ParamRow:
    node: str
    name: str
    type: str
    default: str  #: the value for case 1 (and the case's default preset)
    per_case: bool  #: the default depends on the case
    range: str  #: numeric range, allowed values, or ""
    runtime: bool  #: can be changed while the node runs
    description: str


def _fmt(v: Any) -> str:
    if isinstance(v, str):
        return f'`"{v}"`'
    if isinstance(v, bool):
        return str(v).lower()
    return repr(v)  # exact (a float keeps its ".0": the parameter is a double)


def _range(d: Any) -> str:
    if d.floating_point_range:
        r = d.floating_point_range[0]
        return f"{r.from_value:g} .. {r.to_value:g}"
    if d.integer_range:
        r = d.integer_range[0]
        return f"{r.from_value} .. {r.to_value}"
    choices = d.additional_constraints.removeprefix("one of: ").split(", ") if d.additional_constraints else []
    return ", ".join(f"`{c}`" if c else '`""`' for c in choices)


def _describe(node_name: str, overrides: dict[str, Any]) -> dict[str, tuple[Any, Any]]:
    """{parameter: (value, descriptor)} of one node built with ``overrides``."""
    import rclpy
    from rclpy.context import Context
    from rclpy.parameter import Parameter

    from pneumatic_control.nodes.env import pick_domain_id

    module, cls = NODE_CLASSES[node_name]
    ctx = Context()
    rclpy.init(context=ctx, domain_id=pick_domain_id())  # (the discovery range: the caller's)
    try:
        node = getattr(importlib.import_module(module), cls)(
            context=ctx, start_parameter_services=False,
            parameter_overrides=[Parameter(k, value=v) for k, v in overrides.items()])
        try:
            names = [n for n in node.list_parameters([], 0).names if n not in RCLPY_PARAMETERS]
            values = [p.value for p in node.get_parameters(names)]
            return dict(zip(names, zip(values, node.describe_parameters(names))))
        finally:
            node.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)


#: The "node" column of the parameters every executable declares in ``run_node`` (graph_node too).
EVERY_NODE = "every node"


def _process_rows() -> list[ParamRow]:
    """The parameters ``run_node`` declares on every node (not the node classes): from their specs."""
    from pneumatic_control.nodes.params import PROCESS_PARAMETERS

    return [ParamRow(EVERY_NODE, s.name, _TYPES[s.descriptor().type], _fmt(s.default), False,
                     _range(s.descriptor()), not s.read_only, s.description) for s in PROCESS_PARAMETERS]


def parameter_rows() -> list[ParamRow]:
    """Every parameter of the four nodes, in declaration order (controller: BSMC then PID gains),
    then the ones ``run_node`` declares on every node (:func:`_process_rows`)."""
    from pneumatic_control.core.scenarios import SCENARIO_NAMES

    rows: list[ParamRow] = []
    for node_name in NODE_CLASSES:
        variants = [{}] if node_name != "controller_node" else [{"controller": "bsmc"}, {"controller": "pid"}]
        for extra in variants:
            per_case = {c: _describe(node_name, {"case": c, **extra}) for c in SCENARIO_NAMES}
            shown = per_case[SHOWN_CASE]
            for name, (value, d) in shown.items():
                if any(r.node == node_name and r.name == name for r in rows):
                    continue
                varies = name != "case" and any(per_case[c].get(name, (value,))[0] != value for c in per_case)
                rows.append(ParamRow(node_name, name, _TYPES.get(d.type, str(d.type)), _fmt(value),
                                     varies, _range(d), not d.read_only, d.description))
    return rows + _process_rows()


def markdown_table(rows: list[ParamRow] | None = None, *, node_column: bool = True) -> str:
    """The table of docs/ROS.md's "Parameters" section (``node_column=False``: one node's rows,
    as the reference page of each node has them)."""
    rows = parameter_rows() if rows is None else rows
    node = "| node " if node_column else ""
    out = [f"{node}| parameter | type | default (case 1) | range / values | runtime | description |",
           "|---" * (7 if node_column else 6) + "|"]
    for r in rows:
        default = r.default + (" (the case's)" if r.per_case else "")
        out.append((f"| {r.node} " if node_column else "") + f"| `{r.name}` | {r.type} | {default} | {r.range} | "
                   f"{'**yes**' if r.runtime else 'read-only'} | {r.description} |")
    return "\n".join(out)


if __name__ == "__main__":
    from pneumatic_control.nodes.env import apply_isolated_env

    apply_isolated_env()  # localhost discovery, a domain of its own
    print(markdown_table())
