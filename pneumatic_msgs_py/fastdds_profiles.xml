<?xml version="1.0" encoding="UTF-8" ?>
<!-- Fast DDS profile of the pneumatic_control processes (loaded by pneumatic_msgs_py.dds before
     rclpy.init, unless FASTRTPS_DEFAULT_PROFILES_FILE names a file of the user's).
     Only the reliable writers' heartbeat period is changed (Fast DDS default: 3 s): a reader
     that missed a sample at the transport (its process stopped or starved while the writer went
     on) holds every later sample until the writer's next heartbeat lets it ask for a repair.
     At 3 s that stalled a lockstep loop for up to 3 s; at 50 ms the repair follows within one
     heartbeat. Everything else is Fast DDS's default; the QoS of each topic is set by the code
     (pneumatic_msgs_py/topics.py). -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <data_writer profile_name="pneumatic_control_writer" is_default_profile="true">
    <times>
      <heartbeatPeriod>
        <sec>0</sec>
        <nanosec>50000000</nanosec>
      </heartbeatPeriod>
    </times>
  </data_writer>
</profiles>
