# controller_node settings besides the controller configuration (controller.yaml holds that; both
# files are passed: `--params-file controller.yaml --params-file controller_node.yaml`).
/controller_node:
  ros__parameters:
    scenario: ""                   # scenario name or YAML path; "" = constant reference below
    plant_parameter_set: paper     # the plant the gains are synthesised for (= the plant's set)
    speed_reference_rad_s: 0.0     # without a scenario
    load_torque_nm: 0.0            # without a scenario (feed-forward and dynamometer command)
    start_torque_source: measured  # first command starts from: measured Te | initial_torque_nm
    initial_torque_nm: 0.0         # operating-point torque (`ieds launch --scenario` sets both)
    publish_load_torque: true      # the scenario drives the dynamometer (/ieds/bench/load_torque)
    state_timeout_s: 0.05          # a gap this long in the state stamps -> bumpless reset
    diagnostics_period_s: 1.0
    state_qos:
      reliability: auto            # sim time (lockstep): reliable, real time: best_effort
