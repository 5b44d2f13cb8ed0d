rosbag2_bagfile_information:
  version: 9
  storage_identifier: mcap
  relative_file_paths:
  - case3_bsmc_10s_0.mcap
  duration:
    nanoseconds: 9995357570
  starting_time:
    nanoseconds_since_epoch: 1798109271357722137
  message_count: 14000
  topics_with_message_count:
  - topic_metadata:
      name: /measurement
      type: sensor_msgs/msg/JointState
      serialization_format: cdr
      offered_qos_profiles:
      - history: keep_last
        depth: 10000
        reliability: reliable
        durability: transient_local
        deadline:
          sec: 0
          nsec: 25000000
        lifespan:
          sec: 0
          nsec: 0
        liveliness: automatic
        liveliness_lease_duration:
          sec: 1
          nsec: 0
        avoid_ros_namespace_conventions: false
      type_description_hash: RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e
    message_count: 2000
  - topic_metadata:
      name: /plant/truth
      type: sensor_msgs/msg/JointState
      serialization_format: cdr
      offered_qos_profiles:
      - history: keep_last
        depth: 10000
        reliability: reliable
        durability: transient_local
        deadline:
          sec: 0
          nsec: 25000000
        lifespan:
          sec: 0
          nsec: 0
        liveliness: automatic
        liveliness_lease_duration:
          sec: 1
          nsec: 0
        avoid_ros_namespace_conventions: false
      type_description_hash: RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e
    message_count: 2000
  - topic_metadata:
      name: /plant/timing
      type: sensor_msgs/msg/JointState
      serialization_format: cdr
      offered_qos_profiles:
      - history: keep_last
        depth: 10000
        reliability: reliable
        durability: transient_local
        deadline:
          sec: 0
          nsec: 25000000
        lifespan:
          sec: 0
          nsec: 0
        liveliness: automatic
        liveliness_lease_duration:
          sec: 1
          nsec: 0
        avoid_ros_namespace_conventions: false
      type_description_hash: RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e
    message_count: 2000
  - topic_metadata:
      name: /estimate
      type: sensor_msgs/msg/JointState
      serialization_format: cdr
      offered_qos_profiles:
      - history: keep_last
        depth: 10000
        reliability: reliable
        durability: transient_local
        deadline:
          sec: 0
          nsec: 25000000
        lifespan:
          sec: 0
          nsec: 0
        liveliness: automatic
        liveliness_lease_duration:
          sec: 1
          nsec: 0
        avoid_ros_namespace_conventions: false
      type_description_hash: RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e
    message_count: 2000
  - topic_metadata:
      name: /reference
      type: sensor_msgs/msg/JointState
      serialization_format: cdr
      offered_qos_profiles:
      - history: keep_last
        depth: 10000
        reliability: reliable
        durability: transient_local
        deadline:
          sec: 0
          nsec: 25000000
        lifespan:
          sec: 0
          nsec: 0
        liveliness: automatic
        liveliness_lease_duration:
          sec: 1
          nsec: 0
        avoid_ros_namespace_conventions: false
      type_description_hash: RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e
    message_count: 2000
  - topic_metadata:
      name: /valve_command
      type: sensor_msgs/msg/JointState
      serialization_format: cdr
      offered_qos_profiles:
      - history: keep_last
        depth: 10000
        reliability: reliable
        durability: transient_local
        deadline:
          sec: 0
          nsec: 25000000
        lifespan:
          sec: 0
          nsec: 0
        liveliness: automatic
        liveliness_lease_duration:
          sec: 1
          nsec: 0
        avoid_ros_namespace_conventions: false
      type_description_hash: RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e
    message_count: 2000
  - topic_metadata:
      name: /controller/diagnostics
      type: sensor_msgs/msg/JointState
      serialization_format: cdr
      offered_qos_profiles:
      - history: keep_last
        depth: 10000
        reliability: reliable
        durability: transient_local
        deadline:
          sec: 0
          nsec: 25000000
        lifespan:
          sec: 0
          nsec: 0
        liveliness: automatic
        liveliness_lease_duration:
          sec: 1
          nsec: 0
        avoid_ros_namespace_conventions: false
      type_description_hash: RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e
    message_count: 2000
  compression_format: ''
  compression_mode: ''
  files:
  - path: case3_bsmc_10s_0.mcap
    starting_time:
      nanoseconds_since_epoch: 1798109271357722137
    duration:
      nanoseconds: 9995357570
    message_count: 14000
  custom_data:
    pneumatic_control.namespace: /
    pneumatic_control.case: '3'
    pneumatic_control.controller: bsmc
    pneumatic_control.preset: 200hz
    pneumatic_control.seed: '0'
    pneumatic_control.duration: '10.0'
    pneumatic_control.dt: '0.005'
    pneumatic_control.rate_hz: '200.0'
    pneumatic_control.eso_bandwidth: '40.0'
    pneumatic_control.adaptation: 'true'
    pneumatic_control.measured_supply: 'true'
  ros_distro: jazzy
