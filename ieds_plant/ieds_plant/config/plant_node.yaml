# plant_node settings (ROS 2 parameter file: `plant_node --ros-args --params-file plant_node.yaml`).
# Every key is a declared parameter with a description and a range (`ros2 param describe`); the
# plant's own parameters (motor.rs_ohm, stage1.backlash_um, solver.loop_period_s, ...) come from
# `parameter_set` and may be overridden here as nested keys, e.g. `motor: {rs_ohm: 0.04}`.
# `ieds launch` sets mode, the initial state and duration_s from --mode / --scenario / --duration.
/plant_node:
  ros__parameters:
    mode: lockstep                 # lockstep | realtime (docs/ros.md)
    parameter_set: paper           # paper | consistent | path to a plant YAML
    initial_speed_rad_s: 0.0       # initial steady state (from the scenario)
    initial_load_nm: 0.0
    road_load: true
    duration_s: 0.0                # plant time to run; 0 = until stopped
    command_timeout_ms: 100.0      # realtime: the inverter's watchdog: no command this long = fault
                                   # (the bench's watchdog age; the newest command is applied until then)
    command_grace_periods: 0.3     # realtime: wait this long past a tick for the fresh answer
    fallback: zero_ramp            # zero_ramp | hold | zero
    fallback_ramp_nm_per_s: 400.0  # zero_ramp slope
    resume_ramp_nm_per_s: 400.0    # slope back to the command when commands return
    lockstep_timeout_s: 5.0        # lockstep: no answer this long -> exit 3
    load_sync_timeout_s: 0.5
    startup_timeout_s: 30.0        # wait for the controller (and recorder)
    discovery_settle_s: 0.0        # extra wait once every peer has matched
    wait_for_recorder: false       # `ieds launch --record` sets it
    recorder_window_periods: 80    # lockstep flow control (>= 2 batches, < the publishers' depth 100)
    publish_batches: true          # full-rate current_abc_batch / torque_batch
    batch_periods: 10              # periods per batch message (and per /clock in lockstep)
    state_qos:
      reliability: auto            # lockstep: reliable, realtime: best_effort; see docs/ros.md
      depth: 100
    diagnostics_period_s: 1.0
    progress_period_s: 0.5
