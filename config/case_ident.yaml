# Case ident: the identification run (moves to +-200 mm, then a 30 mm chirp 0.3-4 Hz) under the
# conservative P controller, 4 MPa. Record it and fit the design model:
#   pneumatic run --case ident --record bags/ident && pneumatic identify bags/ident --out plant.yaml
# The values equal pneumatic_control.core.scenarios (test/ros/test_ros_node_cli.py checks). Use
# with any node, e.g.
#   ros2 run pneumatic_control plant_node --ros-args --params-file \
#     $(ros2 pkg prefix pneumatic_control)/share/pneumatic_control/config/case_ident.yaml
# Node keys are '/**/<node>', so the file also works in a namespace (-r __ns:=/cyl_a).
/**:
  ros__parameters:
    case: "ident"
/**/plant_node:
  ros__parameters:
    supply_pressure: 4101325.0  # Pa, absolute
    load_force: 0.0  # N
    disturbance_amplitude: 0.0  # N
    disturbance_frequency: 2.0  # Hz
    rate_hz: 200.0  # Hz
    seed: 0
/**/eso_node:
  ros__parameters:
    preset: "ident"  # its observer bandwidth; set bandwidth (rad/s) to override
    rate_hz: 200.0  # Hz
    # model_file: "plant.yaml"  # design model (from pneumatic identify); '' = the case's plant
/**/controller_node:
  ros__parameters:
    controller: pid  # the identification run needs no model
    preset: "ident"  # gains; override single ones below
    rate_hz: 200.0  # Hz
    # model_file: "plant.yaml"  # design model of the BSMC (from pneumatic identify)
