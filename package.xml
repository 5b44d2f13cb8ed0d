<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>pneumatic_control</name>
  <version>0.1.0</version>
  <description>
    Real-time position control of a pneumatic cylinder: an extended state observer (ESO) feeding a
    backstepping sliding-mode controller (BSMC), with a PID baseline, a simulated plant, and MCAP
    recording and replay. Implements Appl. Sci. "Design of Backstepping Sliding Mode Control for a
    Polishing Robot Pneumatic System Based on the Extended State Observer".
  </description>
  <maintainer email="maintainers@pneumatic-control.invalid">pneumatic_control maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-yaml</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
