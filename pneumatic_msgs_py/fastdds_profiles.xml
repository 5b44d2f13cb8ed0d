<?xml version="1.0" encoding="UTF-8" ?>
<!-- Fast DDS profile of the pneumatic_control processes (loaded by pneumatic_msgs_py.dds before
     rclpy.init, unless FASTRTPS_DEFAULT_PROFILES_FILE names a file of the user's).
     Two things change, everything else is Fast DDS's default (see pneumatic_msgs_py/dds.py):
     - A participant announces itself 30 times at 100 ms when it starts (Fast DDS: 5 times, then
       every 3 s): processes started together (a graph) missed each other's first five and met
       only at the 3 s announcement; with 30 the graph was connected 1.7 s sooner.
     - The reliable writers' heartbeat period (Fast DDS default: 3 s): a reader
     that missed a sample at the transport (its process stopped or starved while the writer went
     on) holds every later sample until the writer's next heartbeat lets it ask for a repair.
     At 3 s that stalled a lockstep loop for up to 3 s; at 50 ms the repair follows within one
     heartbeat. Everything else is Fast DDS's default; the QoS of each topic is set by the code
     (pneumatic_msgs_py/topics.py). -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <participant profile_name="pneumatic_control_participant" is_default_profile="true">
    <rtps>
      <builtin>
        <discovery_config>
          <initialAnnouncements>
            <count>30</count>
            <period>
              <sec>0</sec>
              <nanosec>100000000</nanosec>
            </period>
          </initialAnnouncements>
        </discovery_config>
      </builtin>
    </rtps>
  </participant>
  <data_writer profile_name="pneumatic_control_writer" is_default_profile="true">
    <times>
      <heartbeatPeriod>
        <sec>0</sec>
        <nanosec>50000000</nanosec>
      </heartbeatPeriod>
    </times>
  </data_writer>
</profiles>
