"""Two probe processes for bench_stopped_reader.py, with the 200 Hz topics' QoS.

``python dds_probe.py read --ros-args ...``: subscribes to ``dds_probe`` as a lockstep node
subscribes to its inputs (reliable: :func:`pneumatic_msgs_py.topics.subscription_qos` with
``real_time=False``) and prints ``ARRIVAL <monotonic s> <value>`` for every sample it takes.

``python dds_probe.py write N PERIOD --ros-args ...``: once the reader is matched, publishes
the integers 0..N-1 on ``dds_probe``, one every PERIOD s, with the publishers' QoS
(:func:`pneumatic_msgs_py.topics.publisher_qos`); then waits to be stopped. Fast DDS settings
come from the environment (``FASTRTPS_DEFAULT_PROFILES_FILE``), as for any node.
"""
from __future__ import annotations

import sys
import time

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from std_msgs.msg import Int64

from pneumatic_msgs_py import topics as tp

TOPIC = "dds_probe"


def main() -> int:
    argv = rclpy.utilities.remove_ros_args(sys.argv)
    rclpy.init(args=sys.argv)
    node = Node(f"dds_probe_{argv[1]}")
    try:
        if argv[1] == "read":
            node.create_subscription(Int64, TOPIC, lambda m: print(f"ARRIVAL {time.monotonic():.6f} {m.data}",
                                                                   flush=True), tp.subscription_qos(real_time=False))
            print("READY", flush=True)
            rclpy.spin(node)
        else:
            pub = node.create_publisher(Int64, TOPIC, tp.publisher_qos())
            while pub.get_subscription_count() < 1:
                time.sleep(0.01)
            for k in range(int(argv[2])):
                pub.publish(Int64(data=k))
                time.sleep(float(argv[3]))
            print("WROTE", flush=True)
            rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
