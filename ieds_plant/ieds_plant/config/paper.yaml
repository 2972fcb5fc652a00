# IEDS plant parameters, set "paper": Tables 1-3 of Mo et al. (Processes 2026, 14, 1929) as
# printed, plus documented defaults for what the paper leaves out. Units are in the keys or the
# comments; every field is validated on load (ieds_plant/params.py gives units and ranges).
#
# Table 3 prints base radii (16.21, 49.88, 30.53, 93.78 mm) whose ratios (3.077, 3.072) disagree
# with the tooth ratios (69/23 = 3.0, 85/30 = 2.833). This set keeps the printed radii: they
# reproduce Table 4 and the paper's mean half-shaft torque (40 N·m x 9.45). Loading it warns.
name: paper

motor:              # Table 1
  ld_h: 0.9e-3      # H
  lq_h: 1.8e-3      # H
  psi_f_wb: 0.150   # Wb
  pole_pairs: 4
  rs_ohm: 0.035     # ohm
  torque_max_nm: 180.0   # N·m (printed as "maximum motor power 180 N·m")
  current_max_a: 400.0   # A peak (not in the paper)
  viscous_b_nms: 0.0     # N·m·s/rad, eq. (5) B (not given)

harmonics:          # sources of the 5th/7th current harmonics (not in the paper)
  # psi5/psi7 are fitted by ieds_plant.calibration.calibrate_harmonic_sources so that the
  # uncontrolled i_a at 3000 rpm / 40 N·m has the paper's 5th (8.28 %) and 7th (1.68 %);
  # test_calibration.py re-runs the fit. Saliency turns psi5 into a 7th current too, hence
  # psi7 in anti-phase. Model THD: 8.45 % (paper 8.693 %; the rest needs 11th/13th sources).
  psi5_wb: 8.10604e-3   # Wb, 5th harmonic PM flux (5.4 % of psi_f)
  phi5_rad: 0.0
  psi7_wb: 0.831070e-3  # Wb, 7th harmonic PM flux (0.55 % of psi_f)
  phi7_rad: 3.141592653589793
  cogging_nm: 0.3   # N·m amplitude (not given)
  cogging_order: 48 # per mechanical revolution (48 slots, 8 poles)
  phi_cog_rad: 0.0

inverter:           # the motor controller's current loop (part of the plant)
  v_dc_v: 350.0     # V, Table 1 rated voltage taken as the DC bus
  voltage_margin: 0.75   # fundamental <= 75 % of Vdc/sqrt(3): headroom for the HCI
  f_sample_hz: 10000.0
  bandwidth_hz: 400.0
  dead_time_s: 2.0e-6       # s, typical for EV IGBT inverters (not given)
  dead_time_i_band_a: 5.0
  harmonic_lpf_hz: 50.0

drivetrain:         # Table 2
  i_m: 0.025        # kg·m²
  i_1: 6.5e-4
  i_2: 2.5e-2
  i_3: 6.0e-3
  i_4: 1.4e-1
  i_w: 0.9          # each wheel
  i_v: 160.0
  k_mot: 1.2e+5      # N·m/rad
  k_mid: 2.5e5
  k_a: 8.5e+3        # each half shaft
  k_w: 4.8e+4        # each tyre
  c_mot: 2.5        # N·m·s/rad
  c_mid: 5.0
  c_a: 12.0
  c_w: 25.0

vehicle:            # Table 2
  mass_kg: 1565.0
  rolling_f: 0.013
  frontal_area_m2: 2.25
  drag_cd: 0.237
  tyre_radius_m: 0.315
  grade_rad: 0.0
  wind_kmh: 0.0

stage1:             # Table 3, first stage
  z_p: 23
  z_g: 69
  module_mm: 1.41
  helix_deg: 20.0
  pressure_deg: 18.0
  face_width_mm: 45.0
  rb_p_mm: 16.21    # as printed
  rb_g_mm: 49.88    # as printed
  # Transmission error (docs/model.md, "Mesh excitation"): e0 is the amplitude of F'i, the total
  # tangential composite deviation of GB/T 10095.1 / ISO 1328-1 grade 5, given to each gear;
  # te_model: literal selects eq. 10 as printed (e0 sin(z_p th_p), mesh order only).
  e0_um: 6.0
  te_model: spectrum
  # The split is fitted by `ieds simulate --calibrate-te` on the UNCONTROLLED steady run only
  # (3.11 % torque, 0.10 % motor speed); test_te_calibration.py re-runs the fit. ISO 1328-1
  # alone: long-wave share 0.738, pinion share 0.485. Phases 0 (aligned, the worst case).
  te_long_wave_share: 1.0
  te_pinion_share: 1.0
  backlash_um: 25.0 # half backlash b (not given)
  mesh_damping_ratio: 0.1    # not given; literature range 0.03-0.17
  # Mesh stiffness: ISO 6336-1 method B mean km = 9.005e8 N/m (scale 1). ISO alone puts modes
  # 4-6 at 998.7 / 2408 / 3855 Hz (Table 4: 1114.69 / 1771.65 / 4319.99; -10 / +36 / -11 %).
  # The two scales are the fit of `ieds analyze --calibrate-mesh` (minimax of the relative
  # error of Table 4 modes 3-6, both stages together: max 8.70 %); test_analysis.py re-runs it.
  stiffness_scale: 1.67385   # fitted by `ieds analyze --calibrate-mesh` (km = 1.507e9 N/m)

stage2:             # Table 3, second stage
  z_p: 30
  z_g: 85
  module_mm: 2.16
  helix_deg: 20.4
  pressure_deg: 20.0
  face_width_mm: 48.0
  rb_p_mm: 30.53
  rb_g_mm: 93.78
  e0_um: 8.0
  te_model: spectrum
  te_long_wave_share: 1.0    # fitted with stage1's (one value for both stages)
  te_pinion_share: 0.6359    # fitted (ISO 1328-1: 0.486)
  backlash_um: 35.0
  mesh_damping_ratio: 0.1
  # ISO 6336-1 method B mean km = 9.594e8 N/m (scale 1); see stage1 for the calibration.
  stiffness_scale: 0.567128  # fitted by `ieds analyze --calibrate-mesh` (km = 5.441e8 N/m)

solver:
  dt_s: 25.0e-6         # RK4 sub-step (omega dt = 0.7 at 4.4 kHz; see docs/model.md)
  loop_period_s: 1.0e-3 # one chunk = one loop period
