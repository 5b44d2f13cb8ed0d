"""``graph_node``: the four nodes of one cylinder in one process (``ros2 run pneumatic_control graph_node``).

The composed graph: ``plant_node``, ``eso_node``, ``reference_node`` and ``controller_node``, the
same classes as the separate executables, with the same names, parameters and topics, built in
one process on one rclpy context; one :class:`~pneumatic_control.nodes.hotloop.HotLoop` (one
wait set, this thread) serves the 200 Hz path of all four and one executor thread their
parameter services. Between them the samples go through the process's
:class:`~pneumatic_control.nodes.intra.LocalBus` (the serialized bytes, through the same input
guards, in publication order, no DDS reader); DDS carries each sample only to subscribers outside
the process (the recorder, ``ros2 topic echo``), which see each message once, exactly as from
separate processes. The nodes are built plant, reference, observer, controller: a measurement
reaches the reference node before the observer, so the controller holds the sample's own
reference when its estimate arrives (it never extrapolates one in this graph).

Parameters as for the separate nodes: ``-p name:=value`` applies to every node that declares
``name`` (``case``, ``rate_hz``, ``preset`` are shared on purpose), ``-p plant_node:seed:=3``
to one node (rcl matches that prefix against the full node name: without a namespace only), and
a params file with ``/**/<node>:`` keys (``config/case_*.yaml``) to each node, in a namespace too
(``-r __ns:=/cyl_a`` moves all four). ``ros2 param set /cyl_a/plant_node ...`` works as usual.
``use_sim_time`` applies to the three nodes that support it; the plant is the clock and stays on
its own (``-p clock:=lockstep -p use_sim_time:=true -p exact_reference:=true``: a lockstep graph).
"""
from __future__ import annotations

from typing import Any

from pneumatic_control.nodes import intra
from pneumatic_control.nodes.controller_node import ControllerNode
from pneumatic_control.nodes.eso_node import EsoNode
from pneumatic_control.nodes.params import exit_process, run_node
from pneumatic_control.nodes.reference_node import ReferenceNode
from pneumatic_sim.nodes.plant_node import PlantNode

#: s between two looks for publishers of the graph's topics outside the process.
OUTSIDE_CHECK_PERIOD = 1.0
#: The composed nodes, in the order they are built (the plant waits for its subscribers; the bus
#: delivers a sample to the subscriptions in the order they were made).
NODE_CLASSES = (PlantNode, ReferenceNode, EsoNode, ControllerNode)


def make_graph(**kwargs: Any) -> list[Any]:
    """The four nodes of one cylinder (``**kwargs`` go to every ``Node``: ``context=``, ...).

    Raises:
        UsageError / ValueError: a node refused its parameters (the ones built are destroyed).
    """
    import rclpy
    from rclpy.clock import Clock
    from rclpy.clock_type import ClockType
    from rclpy.parameter import Parameter

    bus = intra.enable(kwargs.get("context") or rclpy.get_default_context())
    nodes: list[Any] = []
    try:
        for cls in NODE_CLASSES:
            kw = dict(kwargs)
            if cls is PlantNode:  # use_sim_time for the process is for the others: the plant is the clock
                kw["parameter_overrides"] = [*kw.get("parameter_overrides", []),
                                             Parameter("use_sim_time", value=False)]
            nodes.append(cls(**kw))
    except BaseException:
        for n in nodes:
            n.destroy_node()
        raise
    plant = nodes[0]

    def outside() -> None:  # (the composed graph is closed: say so when someone else publishes)
        for line in bus.outside_publishers(plant):
            plant.get_logger().warning(line)

    plant.create_timer(OUTSIDE_CHECK_PERIOD, outside, clock=Clock(clock_type=ClockType.STEADY_TIME))
    return nodes


def main(args: list[str] | None = None) -> int:
    """Entry point (``python -m pneumatic_control.nodes.graph_node --ros-args ...``)."""
    return run_node(make_graph, "graph_node", args)


if __name__ == "__main__":
    exit_process(main())
