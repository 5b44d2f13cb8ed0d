"""The ROS 2 side of the control graph: thin adapters over :mod:`pneumatic_control.core`.

Nodes: :mod:`.eso_node`, :mod:`.controller_node`, :mod:`.reference_node` (plant_node is in
:mod:`pneumatic_sim.nodes`). Shared machinery: :mod:`.params` (validated parameters and the
``main`` of every node), :mod:`.hotloop` (the 200 Hz wait set), :mod:`.matching` (which inputs the
controller answers, pure Python), :mod:`.env` (environment of processes that start nodes).
"""
