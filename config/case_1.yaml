# Case 1: 200 mm sine at 0.25 Hz, 40 N load, 4 MPa
# Parameters of every node for case '1'; the values equal pneumatic_control.core.scenarios
# (test/ros/test_config.py checks). Use with any node, e.g.
#   ros2 run pneumatic_control plant_node --ros-args --params-file \
#     $(ros2 pkg prefix pneumatic_control)/share/pneumatic_control/config/case_1.yaml
# Node keys are '/**/<node>', so the file also works in a namespace (-r __ns:=/cyl_a).
/**:
  ros__parameters:
    case: "1"
/**/plant_node:
  ros__parameters:
    supply_pressure: 4101325.0  # Pa, absolute
    load_force: 40.0  # N
    disturbance_amplitude: 0.0  # N
    disturbance_frequency: 2.0  # Hz
    rate_hz: 200.0  # Hz
    seed: 0
/**/eso_node:
  ros__parameters:
    preset: "200hz"  # its observer bandwidth; set bandwidth (rad/s) to override
    rate_hz: 200.0  # Hz
/**/controller_node:
  ros__parameters:
    controller: bsmc  # or pid
    preset: "200hz"  # gains; override single ones below
    rate_hz: 200.0  # Hz
    # bsmc: {k1, k2, k3, c1, c2}   pid: {kp, ki, kd, derivative_filter, tracking_time}
    # e.g.  bsmc:
    #         k3: 80.0  # 1/s
