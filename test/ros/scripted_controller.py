"""A stand-in controller process for the plant tests: answers every ``measurement`` with a constant
valve command, as ``controller_node`` would (same node name, same topics and QoS).

``python scripted_controller.py VOLTS [NODE_NAME] --ros-args ...``
"""
from __future__ import annotations

import sys

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node

from pneumatic_msgs_py import topics as tp


def main() -> int:
    argv = rclpy.utilities.remove_ros_args(sys.argv)
    volts = float(argv[1])
    rclpy.init(args=sys.argv)
    node = Node(argv[2] if len(argv) > 2 else "controller_node")
    pub = node.create_publisher(tp.VALVE_COMMAND.msg_type, tp.VALVE_COMMAND.name, tp.CONTROL_QOS)

    def answer(msg):
        stamp, _ = tp.decode(tp.MEASUREMENT, msg)
        pub.publish(tp.encode(tp.VALVE_COMMAND, (volts, volts), stamp))

    node.create_subscription(tp.MEASUREMENT.msg_type, tp.MEASUREMENT.name, answer, tp.CONTROL_QOS)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
