# The mapping of the shipped bench DBC (ieds_bench.dbc): which message and signal serves each
# role of the bridge (docs/can.md, "Bringing your own bench"). A bench profile without a
# `mapping:` key uses this file. Every signal is in SI units already (N·m, rad/s, A, V, rad;
# temperatures in °C, the batch's sample period in µs), so no conversion is needed: the DBC's
# values are the bridge's.
host_node: HOST
limits:                       # what the signals must cover (the paper's drive)
  motor_speed_rpm: 16000
  motor_torque_nm: 180
  current_a: 600
  harmonic_voltage_v: 60
  harmonic_current_a: 40
  dc_bus_v: 350
protection:
  required: counter_and_checksum   # every command message: alive counter and checksum
  default:                         # every message that carries a role
    counter: {signal: counter, width: 4}
    checksum: {signal: crc, algorithm: crc8_sae_j1850, prefix: frame_id_le16}
roles:
  # host -> motor controller
  torque_command: {message: MC_Command, signal: torque_ref_nm}
  enable_request: {message: MC_Command, signal: enable, values: {armed: 1, disarmed: 0, estop: 0}}
  estop_request: {message: MC_Command, signal: estop}
  harmonic_voltage_d5: {message: MC_HarmonicVoltage, signal: u_d5_v}
  harmonic_voltage_q5: {message: MC_HarmonicVoltage, signal: u_q5_v}
  harmonic_voltage_d7: {message: MC_HarmonicVoltage, signal: u_d7_v}
  harmonic_voltage_q7: {message: MC_HarmonicVoltage, signal: u_q7_v}
  heartbeat_state:
    message: HOST_Heartbeat
    signal: host_state
    values: {disarmed: 0, armed: 1, estop: 2, fault: 3}
  heartbeat_estop: {message: HOST_Heartbeat, signal: host_estop}
  # host -> dynamometer
  dyn_load_torque: {message: DYN_Command, signal: dyn_load_torque_nm}
  dyn_speed_setpoint: {message: DYN_Command, signal: dyn_speed_setpoint_radps}
  dyn_mode: {message: DYN_Command, signal: dyn_mode, values: {off: 0, torque: 1, speed: 2}}
  dyn_enable: {message: DYN_Command, signal: dyn_enable}
  # motor controller -> host
  motor_speed: {message: MC_Feedback1, signal: motor_speed_radps}
  torque_estimate: {message: MC_Feedback1, signal: te_nm}
  motor_angle: {message: MC_Feedback1, signal: motor_angle_rad}
  i_d: {message: MC_CurrentDQ, signal: i_d_a}
  i_q: {message: MC_CurrentDQ, signal: i_q_a}
  theta_e: {message: MC_CurrentDQ, signal: theta_e_rad}
  harmonic_current_d5: {message: MC_HarmonicCurrent, signal: i_d5_a}
  harmonic_current_q5: {message: MC_HarmonicCurrent, signal: i_q5_a}
  harmonic_current_d7: {message: MC_HarmonicCurrent, signal: i_d7_a}
  harmonic_current_q7: {message: MC_HarmonicCurrent, signal: i_q7_a}
  phase_current_a: {message: MC_PhaseCurrent, signal: i_a_a}
  phase_current_b: {message: MC_PhaseCurrent, signal: i_b_a}
  phase_current_c: {message: MC_PhaseCurrent, signal: i_c_a}
  phase_current_batch:
    message: MC_PhaseCurrentFD
    samples:                  # oldest first, [a, b, c]
      - [i_a_0_a, i_b_0_a, i_c_0_a]
      - [i_a_1_a, i_b_1_a, i_c_1_a]
      - [i_a_2_a, i_b_2_a, i_c_2_a]
      - [i_a_3_a, i_b_3_a, i_c_3_a]
      - [i_a_4_a, i_b_4_a, i_c_4_a]
      - [i_a_5_a, i_b_5_a, i_c_5_a]
      - [i_a_6_a, i_b_6_a, i_c_6_a]
      - [i_a_7_a, i_b_7_a, i_c_7_a]
      - [i_a_8_a, i_b_8_a, i_c_8_a]
      - [i_a_9_a, i_b_9_a, i_c_9_a]
    sample_period: {signal: sample_period_us}
  dc_bus_voltage: {message: MC_Status, signal: dc_bus_voltage_v}
  inverter_temperature: {message: MC_Status, signal: inverter_temp_c}
  inverter_state:
    message: MC_Status
    signal: mc_state
    values: {init: 0, standby: 1, ready: 2, running: 3, fault: 4, estop: 5}
  power_stage_on: {message: MC_Status, signal: mc_armed}
  mc_fault_overcurrent: {message: MC_Status, signal: fault_overcurrent}
  mc_fault_overvoltage: {message: MC_Status, signal: fault_overvoltage}
  mc_fault_undervoltage: {message: MC_Status, signal: fault_undervoltage}
  mc_fault_overtemp: {message: MC_Status, signal: fault_overtemp}
  mc_fault_overspeed: {message: MC_Status, signal: fault_overspeed}
  mc_fault_position_sensor: {message: MC_Status, signal: fault_position_sensor}
  mc_fault_cmd_timeout: {message: MC_Status, signal: fault_cmd_timeout}
  mc_fault_cmd_crc: {message: MC_Status, signal: fault_cmd_crc}
  # dynamometer -> host
  shaft_torque: {message: DYN_Feedback, signal: dyn_shaft_torque_nm}
  wheel_speed: {message: DYN_Feedback, signal: wheel_speed_radps}
  wheel_angle: {message: DYN_Feedback, signal: wheel_angle_rad}
  vehicle_speed: {message: DYN_VehicleSim, signal: vehicle_speed_radps}
  vehicle_angle: {message: DYN_VehicleSim, signal: vehicle_angle_rad}
  dyn_state:
    message: DYN_Status
    signal: dyn_state
    values: {off: 0, ready: 1, torque_control: 2, speed_control: 3, fault: 4}
  dyn_fault_overspeed: {message: DYN_Status, signal: dyn_fault_overspeed}
  dyn_fault_overtorque: {message: DYN_Status, signal: dyn_fault_overtorque}
  dyn_fault_cmd_timeout: {message: DYN_Status, signal: dyn_fault_cmd_timeout}
  dyn_fault_drive: {message: DYN_Status, signal: dyn_fault_drive}
  road_load: {message: DYN_Status, signal: dyn_road_load_nm}
