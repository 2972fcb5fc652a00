# recorder_node on a bench run (`ieds launch sim-can|hil --record NAME`), on top of
# recorder_node.yaml: the bench has no /clock (real time) and no full-rate torque_batch, so the
# recorder does not wait for publishers of those.
/recorder_node:
  ros__parameters:
    expect_topics:
      - /ieds/drivetrain/joint_states
      - /ieds/motor/current_dq
      - /ieds/motor/current_abc
      - /ieds/motor/harmonic_current
      - /ieds/motor/current_abc_batch
      - /ieds/command/motor_torque
      - /ieds/command/harmonic_voltage
      - /ieds/command/speed_reference
      - /ieds/bench/load_torque
