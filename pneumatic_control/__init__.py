"""ESO + backstepping sliding-mode position control of a pneumatic cylinder (ROS 2 Jazzy).

Where things live (docs/ARCHITECTURE.md has the picture):

* :mod:`pneumatic_control.core` -- the pure control core (no rclpy): design model (Eq. 10),
  observer (Eq. 12), BSMC (Eq. 25) and PID, references, scenarios, metrics, the offline
  closed-loop simulator and gain tuning.
* :mod:`pneumatic_control.nodes` -- the ROS 2 adapters: eso_node, controller_node,
  reference_node, their parameter tables, the 200 Hz hot loop and the process main.
* :mod:`pneumatic_control.harness` -- the graph run headless from Python (``run_graph``) and its
  metrics.
* :mod:`pneumatic_control.bag` -- recording, replay, recovery and analysis of MCAP bags.
* :mod:`pneumatic_control.cli` -- the ``pneumatic`` command line.

The plant physics and plant_node are in :mod:`pneumatic_sim`; topic names, types and QoS in
:mod:`pneumatic_msgs_py`.
"""
