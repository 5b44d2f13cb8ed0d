"""Topic contract of the pneumatic_control graph (names, types, QoS, field layout).

``samples`` holds the per-sample NamedTuples (pure Python); ``topics`` adds the ROS side.
"""
