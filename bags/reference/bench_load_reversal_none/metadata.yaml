rosbag2_bagfile_information:
  compression_format: ''
  compression_mode: ''
  custom_data:
    ieds.bench.dyno_bench: 'true'
    ieds.bench.emulator: '{"latency_ms": 0.3, "jitter_ms": 0.2, "command_latency_ms":
      0.2, "drop_rate": 0.001, "noise": {"motor_speed_radps": 0.02, "wheel_speed_radps":
      0.005, "te_nm": 0.2, "dyn_shaft_torque_nm": 1.0, "phase_current_a": 0.1}, "bias":
      {"dyn_shaft_torque_nm": 5.0}, "seed": 20240607}'
    ieds.bench.plant: '{"drivetrain.i_m": 0.025750000000000002, "drivetrain.i_w":
      0.927, "drivetrain.i_v": 164.8, "drivetrain.k_a": 8075.0}'
    ieds.controller: none
    ieds.duration_s: '6'
    ieds.mode: bench
    ieds.rate_hz: '1000'
    ieds.reference: bench emulator reference data set
    ieds.scenario: load_reversal
    ieds.source: 'bench-emulator (run_closed_loop: the whole CAN path, lockstep)'
  duration:
    nanoseconds: 5998000000
  files:
  - duration:
      nanoseconds: 5998000000
    message_count: 24505
    path: bench_load_reversal_none.mcap
    starting_time:
      nanoseconds_since_epoch: 1767225600001000000
  message_count: 24505
  relative_file_paths:
  - bench_load_reversal_none.mcap
  ros_distro: rosbags
  starting_time:
    nanoseconds_since_epoch: 1767225600001000000
  storage_identifier: mcap
  topics_with_message_count:
  - message_count: 5999
    topic_metadata:
      name: /ieds/drivetrain/joint_states
      offered_qos_profiles:
      - avoid_ros_namespace_conventions: false
        deadline:
          nsec: 854775807
          sec: 9223372036
        depth: 10
        durability: volatile
        history: keep_last
        lifespan:
          nsec: 854775807
          sec: 9223372036
        liveliness: automatic
        liveliness_lease_duration:
          nsec: 854775807
          sec: 9223372036
        reliability: reliable
      serialization_format: cdr
      type: sensor_msgs/msg/JointState
      type_description_hash: 
        RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e
  - message_count: 5999
    topic_metadata:
      name: /ieds/motor/harmonic_current
      offered_qos_profiles:
      - avoid_ros_namespace_conventions: false
        deadline:
          nsec: 854775807
          sec: 9223372036
        depth: 10
        durability: volatile
        history: keep_last
        lifespan:
          nsec: 854775807
          sec: 9223372036
        liveliness: automatic
        liveliness_lease_duration:
          nsec: 854775807
          sec: 9223372036
        reliability: reliable
      serialization_format: cdr
      type: sensor_msgs/msg/JointState
      type_description_hash: 
        RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e
  - message_count: 501
    topic_metadata:
      name: /ieds/motor/current_abc_batch
      offered_qos_profiles:
      - avoid_ros_namespace_conventions: false
        deadline:
          nsec: 854775807
          sec: 9223372036
        depth: 10
        durability: volatile
        history: keep_last
        lifespan:
          nsec: 854775807
          sec: 9223372036
        liveliness: automatic
        liveliness_lease_duration:
          nsec: 854775807
          sec: 9223372036
        reliability: reliable
      serialization_format: cdr
      type: sensor_msgs/msg/JointState
      type_description_hash: 
        RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e
  - message_count: 5999
    topic_metadata:
      name: /ieds/command/motor_torque
      offered_qos_profiles:
      - avoid_ros_namespace_conventions: false
        deadline:
          nsec: 854775807
          sec: 9223372036
        depth: 10
        durability: volatile
        history: keep_last
        lifespan:
          nsec: 854775807
          sec: 9223372036
        liveliness: automatic
        liveliness_lease_duration:
          nsec: 854775807
          sec: 9223372036
        reliability: reliable
      serialization_format: cdr
      type: geometry_msgs/msg/WrenchStamped
      type_description_hash: 
        RIHS01_8dc3deaf06b2ab281f9f9a742a8961c328ca7cec16e3fd6586d3a5c83fa78f77
  - message_count: 5999
    topic_metadata:
      name: /ieds/command/speed_reference
      offered_qos_profiles:
      - avoid_ros_namespace_conventions: false
        deadline:
          nsec: 854775807
          sec: 9223372036
        depth: 10
        durability: volatile
        history: keep_last
        lifespan:
          nsec: 854775807
          sec: 9223372036
        liveliness: automatic
        liveliness_lease_duration:
          nsec: 854775807
          sec: 9223372036
        reliability: reliable
      serialization_format: cdr
      type: geometry_msgs/msg/Vector3Stamped
      type_description_hash: 
        RIHS01_d4829622288cbb443886e7ea94ea5671a3b1be6bab4ad04224432a65f7d7887a
  - message_count: 2
    topic_metadata:
      name: /ieds/bench/load_torque
      offered_qos_profiles:
      - avoid_ros_namespace_conventions: false
        deadline:
          nsec: 854775807
          sec: 9223372036
        depth: 10
        durability: volatile
        history: keep_last
        lifespan:
          nsec: 854775807
          sec: 9223372036
        liveliness: automatic
        liveliness_lease_duration:
          nsec: 854775807
          sec: 9223372036
        reliability: reliable
      serialization_format: cdr
      type: geometry_msgs/msg/WrenchStamped
      type_description_hash: 
        RIHS01_8dc3deaf06b2ab281f9f9a742a8961c328ca7cec16e3fd6586d3a5c83fa78f77
  - message_count: 6
    topic_metadata:
      name: /diagnostics
      offered_qos_profiles:
      - avoid_ros_namespace_conventions: false
        deadline:
          nsec: 854775807
          sec: 9223372036
        depth: 10
        durability: volatile
        history: keep_last
        lifespan:
          nsec: 854775807
          sec: 9223372036
        liveliness: automatic
        liveliness_lease_duration:
          nsec: 854775807
          sec: 9223372036
        reliability: reliable
      serialization_format: cdr
      type: diagnostic_msgs/msg/DiagnosticArray
      type_description_hash: 
        RIHS01_5a8a36efb05fb25070fa0fb3810290c0e6cd4862b54a8fb975a1ee8dc55a333e
  version: 9
