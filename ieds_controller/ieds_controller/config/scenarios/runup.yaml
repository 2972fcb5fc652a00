# Run-up through the critical speeds (not in the paper's Section 4): from standstill to
# 3200 rpm at 200 rpm/s with the road load on, then hold. Crosses the critical speeds the paper
# lists (Section 2, Campbell diagram: order 11 x modes 1-3 at 61.5, 218.6, 2503.2 rpm; order 34
# x modes 1-5 at 19.9, 70.7, 809.3, 1967.1, 3126.4 rpm) and the 6th electrical order (24th
# mechanical) of the flux harmonics. The HCI is enabled above 600 rpm (controller.yaml).
name: runup
description: >
  0 -> 3200 rpm ramp over 1-17 s (200 rpm/s), hold to 20 s, road load on, no external load.
duration_s: 20.0
road_load: true
initial:
  speed_rpm: 0.0
  load_torque_nm: 0.0
speed_reference:
  - {t_s: 0.0, speed_rpm: 0.0}
  - {t_s: 1.0, speed_rpm: 0.0}
  - {t_s: 17.0, speed_rpm: 3200.0}
load_torque:
  - {t_s: 0.0, torque_nm: 0.0}
windows:
  ramp: [1.0, 17.0]
  hold: [18.0, 20.0]
events:
  ramp_start: 1.0
  ramp_end: 17.0
