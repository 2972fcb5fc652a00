# Paper Section 4.1, Figure 18: 40 N·m load for 3 s, then -40 N·m (driving -> braking), 6 s in
# all, starting from the 3000 rpm steady state ("the motor first operates stably for 3 s ...;
# subsequently, a reverse load torque of -40 N·m is applied at the 3 s mark").
# Note: Figure 18's curves (peak vehicle speed ~8.7 km/h, motor speed ~110 rad/s, an
# acceleration phase from 0 to 3 s) do not fit a 3000 rpm steady state (3000 rpm is ~38 km/h
# with the printed radii); we follow the text. Compare settling times and peak ratios, not
# absolute speeds.
name: load_reversal
description: >
  3000 rpm speed reference, 40 N·m motor-side load stepping to -40 N·m at 3.0 s, no road load
  (dynamometer bench); settling of motor speed and half-shaft torque after the step.
duration_s: 6.0
road_load: false
initial:
  speed_rpm: 3000.0
  load_torque_nm: 40.0
speed_reference:
  - {t_s: 0.0, speed_rpm: 3000.0}
load_torque:
  - {t_s: 0.0, torque_nm: 40.0}
  - {t_s: 3.0, torque_nm: -40.0}
windows:
  fluctuation: [2.0, 2.5]     # steady state before the step
  before_step: [2.0, 3.0]     # initial value for settling
  after_step: [3.0, 6.0]      # settling analysis
  final: [5.4, 6.0]           # final value (last 20 % after the step)
events:
  load_step: 3.0
paper:                        # Section 4.1 text (Figure 18)
  settling_time_s_uncontrolled: 1.5
  settling_time_s_pd_hci: 0.25
  settling_reduction_pct_min: 80.0
  half_shaft_torque_min_nm_uncontrolled: -1200.0
  half_shaft_torque_min_nm_pd_hci: -750.0
  half_shaft_torque_max_nm_uncontrolled: 250.0
  half_shaft_torque_max_nm_pd_hci: 200.0
  accel_min_m_s2_uncontrolled: -2.8
  accel_min_m_s2_pd_hci: -2.3
