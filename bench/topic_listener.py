"""A stand-in for a user's ``ros2 topic hz`` / ``ros2 topic echo`` beside the graph (bench tool).

    ROS_DOMAIN_ID=N .venv/bin/python bench/topic_listener.py [--namespace /cyl_1]

Subscribes to every 200 Hz topic of the contract (the ros2cli tools' default QoS: reliable,
volatile, keep last 10), spins rclpy's ``SingleThreadedExecutor`` as ros2cli does and
deserializes every message into its Python object (as ``echo`` does; ``hz`` does less), until
SIGINT or SIGTERM; then prints how many messages it got per topic and exits 0.
"""
from __future__ import annotations

import argparse
import signal
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--namespace", default="/", help="namespace of the graph (default /)")
    a = p.parse_args(argv)
    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.qos import QoSProfile

    from pneumatic_msgs_py import topics as tp

    rclpy.init(signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
    node = Node("topic_listener", namespace=a.namespace)
    counts = {t.name: 0 for t in tp.TOPICS}

    def count(name: str):
        def cb(msg) -> None:
            counts[name] += 1
        return cb

    for t in tp.TOPICS:
        node.create_subscription(t.msg_type, t.name, count(t.name), QoSProfile(depth=10))
    stop = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.append(1))
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    try:
        while not stop:
            ex.spin_once(timeout_sec=0.1)
    except (ExternalShutdownException, KeyboardInterrupt):
        pass
    print("topic_listener: " + ", ".join(f"{n} {c}" for n, c in counts.items()), flush=True)
    ex.shutdown()
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
