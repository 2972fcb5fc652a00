# Mapping of the example vendor bench (vendor_example.dbc: a fictional inverter INV and
# dynamometer DYNO, 29-bit ids, their own units, protection and handshake), docs/can.md,
# "Bringing your own bench". Shared by the FD and the classic variant of the bench
# (bench_vendor_fd.yaml, bench_vendor_classic.yaml): the bus and the rates are the profiles'.
description: example vendor bench (docs)
host_node: PC
limits:                           # the machine behind the DBC: what its signals must cover
  motor_speed_rpm: 16000
  motor_torque_nm: 180
  current_a: 600
  harmonic_voltage_v: 60
  harmonic_current_a: 40
  dc_bus_v: 350
protection:
  required: counter_and_checksum  # every command message has both (refused otherwise)
  messages:
    PC_Alive:
      counter: {signal: Alive_Ctr, width: 4}
      checksum: {signal: Alive_Chks, algorithm: sum_complement8}
    PC_InvCtrl:                   # the torque command: XOR-8 and a 4-bit alive counter
      counter: {signal: InvCtrl_Alive, width: 4}
      checksum: {signal: InvCtrl_Chks, algorithm: xor8}
    PC_InvHarm:
      counter: {signal: Harm_Alive, width: 4}
      checksum: {signal: Harm_Crc, algorithm: crc8_autosar}
    PC_DynoCmd:                   # AUTOSAR E2E profile 1: counter 0..14, data id both bytes
      counter: {signal: DynCmd_E2ECtr, width: 4}
      checksum: {signal: DynCmd_E2ECrc, algorithm: e2e_p01, data_id: 0x0B20, data_id_mode: both}
    INV_Fast:
      counter: {signal: Fast_Ctr, width: 4}
      checksum: {signal: Fast_Crc, algorithm: crc8_sae_j1850}
    INV_Currents:
      counter: {signal: Cur_Ctr, width: 4}
      checksum: {signal: Cur_Crc, algorithm: crc8, poly: 0x07, init: 0x00}
    INV_Harmonic:
      counter: {signal: Hc_Ctr, width: 4}
      checksum: {signal: Hc_Crc, algorithm: crc8, poly: 0x9B, init: 0xFF}
    INV_PhaseFD:
      counter: {signal: PhFd_Ctr, width: 4}
      checksum: {signal: PhFd_Crc, algorithm: crc8_sae_j1850}
    INV_Phase:
      counter: {signal: Ph_Ctr, width: 4}
      checksum: {signal: Ph_Crc, algorithm: crc8_sae_j1850}
    INV_Status:                   # the 29-bit id is covered too, 4 bytes little-endian
      counter: {signal: St_Ctr, width: 4}
      checksum: {signal: St_Crc, algorithm: crc8_sae_j1850, prefix: frame_id_le32}
    DYNO_Fast:
      counter: {signal: Dy_Ctr, width: 4}
      checksum: {signal: Dy_Crc, algorithm: crc8_sae_j1850}
    DYNO_VehSim:                  # alive counter only
      counter: {signal: Vs_Ctr, width: 4}
    DYNO_Status:
      counter: {signal: Ds_Ctr, width: 4}
      checksum: {signal: Ds_Chks, algorithm: xor8}
roles:
  # bench PC -> inverter
  torque_command: {message: PC_InvCtrl, signal: InvCtrl_TqReq}          # Nm (0.1, offset)
  enable_request:                 # the handshake: TORQUE to enable, STANDBY when disarmed
    message: PC_InvCtrl
    signal: InvCtrl_Mode
    values: {armed: TORQUE, disarmed: STANDBY, estop: "OFF"}
  estop_request: {message: PC_InvCtrl, signal: InvCtrl_EStop}
  harmonic_voltage_d5: {message: PC_InvHarm, signal: Harm_Ud5}
  harmonic_voltage_q5: {message: PC_InvHarm, signal: Harm_Uq5}
  harmonic_voltage_d7: {message: PC_InvHarm, signal: Harm_Ud7}
  harmonic_voltage_q7: {message: PC_InvHarm, signal: Harm_Uq7}
  heartbeat_state:
    message: PC_Alive
    signal: Alive_State
    values: {disarmed: IDLE, armed: ACTIVE, estop: ESTOP, fault: FAULT}
  heartbeat_estop: {message: PC_Alive, signal: Alive_EStop}
  # bench PC -> dynamometer
  dyn_load_torque: {message: PC_DynoCmd, signal: DynCmd_LoadTq}         # Nm (0.1, offset)
  dyn_speed_setpoint: {message: PC_DynoCmd, signal: DynCmd_SpdSet}      # rpm -> rad/s
  dyn_mode: {message: PC_DynoCmd, signal: DynCmd_Mode, values: {"off": "OFF", torque: TORQUE, speed: SPEED}}
  dyn_enable: {message: PC_DynoCmd, signal: DynCmd_Enable}
  # inverter -> bench PC
  motor_speed: {message: INV_Fast, signal: Fast_MotSpd}                 # rpm -> rad/s
  torque_estimate: {message: INV_Fast, signal: Fast_MotTq}
  motor_angle: {message: INV_Fast, signal: Fast_MotAngle}               # deg -> rad, wraps
  i_d: {message: INV_Currents, signal: Cur_Id}                          # dA -> A
  i_q: {message: INV_Currents, signal: Cur_Iq}
  theta_e: {message: INV_Currents, signal: Cur_ThetaE}                  # deg (Motorola)
  harmonic_current_d5: {message: INV_Harmonic, signal: Hc_Id5}
  harmonic_current_q5: {message: INV_Harmonic, signal: Hc_Iq5}
  harmonic_current_d7: {message: INV_Harmonic, signal: Hc_Id7}
  harmonic_current_q7: {message: INV_Harmonic, signal: Hc_Iq7}
  phase_current_a: {message: INV_Phase, signal: Ph_A}
  phase_current_b: {message: INV_Phase, signal: Ph_B}
  phase_current_c: {message: INV_Phase, signal: Ph_C}
  phase_current_batch:
    message: INV_PhaseFD
    samples:                      # oldest first, [a, b, c]
      - [PhFd_A0, PhFd_B0, PhFd_C0]
      - [PhFd_A1, PhFd_B1, PhFd_C1]
      - [PhFd_A2, PhFd_B2, PhFd_C2]
      - [PhFd_A3, PhFd_B3, PhFd_C3]
      - [PhFd_A4, PhFd_B4, PhFd_C4]
      - [PhFd_A5, PhFd_B5, PhFd_C5]
      - [PhFd_A6, PhFd_B6, PhFd_C6]
      - [PhFd_A7, PhFd_B7, PhFd_C7]
      - [PhFd_A8, PhFd_B8, PhFd_C8]
      - [PhFd_A9, PhFd_B9, PhFd_C9]
    sample_period: {signal: PhFd_SmpPer}
  inverter_state:                 # multiplexed: page 0 of INV_Status
    message: INV_Status
    signal: St_State
    values: {init: "OFF", standby: PRECHARGE, ready: READY, running: RUN, fault: FAULT,
             estop: EMERGENCY}
  power_stage_on: {message: INV_Status, signal: St_PwrOn}
  mc_fault_overcurrent: {message: INV_Status, signal: St_FltOC}
  mc_fault_overvoltage: {message: INV_Status, signal: St_FltOV}
  mc_fault_undervoltage: {message: INV_Status, signal: St_FltUV}
  mc_fault_overtemp: {message: INV_Status, signal: St_FltOT}
  mc_fault_overspeed: {message: INV_Status, signal: St_FltOS}
  mc_fault_position_sensor: {message: INV_Status, signal: St_FltRes}
  mc_fault_cmd_timeout: {message: INV_Status, signal: St_FltCmdTo}
  mc_fault_cmd_crc: {message: INV_Status, signal: St_FltCmdChk}
  dc_bus_voltage: {message: INV_Status, signal: St_DcVolt}              # page 1
  inverter_temperature: {message: INV_Status, signal: St_InvTemp}       # page 1
  # dynamometer -> bench PC
  shaft_torque: {message: DYNO_Fast, signal: Dy_ShaftTq, sign: -1}      # positive braking
  wheel_speed: {message: DYNO_Fast, signal: Dy_WhlSpd}                  # rpm
  vehicle_speed: {message: DYNO_VehSim, signal: Vs_VehSpd}              # km/h, float
  road_load: {message: DYNO_VehSim, signal: Vs_RoadLoad}
  dyn_state:
    message: DYNO_Status
    signal: Ds_State
    values: {"off": "OFF", ready: READY, torque_control: TORQUE, speed_control: SPEED,
             fault: FAULT}
  dyn_fault_overspeed: {message: DYNO_Status, signal: Ds_FltOS}
  dyn_fault_overtorque: {message: DYNO_Status, signal: Ds_FltOT}
  dyn_fault_cmd_timeout: {message: DYNO_Status, signal: Ds_FltTo}
  dyn_fault_drive: {message: DYNO_Status, signal: Ds_FltDrv}
