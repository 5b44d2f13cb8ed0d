# The control law of `ros2 launch pneumatic_control pneumatic.launch.py controller:=...`, given to
# the controller node after the case's params file. It is the node's own entry ('/**/controller_node')
# on purpose: rcl ranks a node's own entries above '/**' ones (which a launch file's parameter
# dict becomes), so in a dict the case file's `controller` would win; of two own entries, the
# later one counts. The value is the launch argument `controller`, substituted by launch_ros
# (ParameterFile with allow_substs).
/**/controller_node:
  ros__parameters:
    controller: $(var controller)
