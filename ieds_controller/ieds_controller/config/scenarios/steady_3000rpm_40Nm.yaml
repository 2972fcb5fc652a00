# Paper Section 4.1, Figure 17: steady state at 3000 rpm with a 40 N·m load (motor side).
# The paper's mean half-shaft torque (379.56 N·m = 40 N·m x 9.45, the ratio of the printed base
# radii, total of both half shafts) shows no road load: the dynamometer replaces the road.
# "The motor first operates stably": the run starts from the steady operating point.
name: steady_3000rpm_40Nm
description: >
  3000 rpm speed reference, 40 N·m motor-side load, no road load (dynamometer bench); torque and
  speed fluctuation over 2.0-2.5 s, i_a THD over 2.0-2.05 s (10 electrical periods).
duration_s: 3.0
road_load: false
initial:
  speed_rpm: 3000.0
  load_torque_nm: 40.0
speed_reference:
  - {t_s: 0.0, speed_rpm: 3000.0}
load_torque:
  - {t_s: 0.0, torque_nm: 40.0}
windows:
  fluctuation: [2.0, 2.5]     # half-shaft torque and motor speed fluctuation rates
  thd: [2.0, 2.05]            # i_a THD and 5th/7th amplitudes
paper:                        # Section 4.1 text (Figure 17)
  torque_fluctuation_pct_uncontrolled: 3.11
  torque_fluctuation_pct_pd_hci: 1.96
  half_shaft_torque_pp_nm_uncontrolled: 11.8002
  half_shaft_torque_pp_nm_pd_hci: 7.5239
  half_shaft_torque_mean_nm_uncontrolled: 379.5594
  half_shaft_torque_mean_nm_pd_hci: 383.0341
  speed_fluctuation_pct_uncontrolled: 0.10
  speed_fluctuation_pct_pd_hci: 0.03
  speed_pp_rpm_uncontrolled: 3.0361
  speed_pp_rpm_pd_hci: 0.7523
  thd_pct_uncontrolled: 8.693
  thd_pct_pd_hci: 1.772
  harmonic_5_pct_uncontrolled: 8.28
  harmonic_7_pct_uncontrolled: 1.68
  harmonic_5_amp_a_uncontrolled: 6.9523
  harmonic_7_amp_a_uncontrolled: 1.4085
