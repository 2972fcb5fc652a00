# The paper's Section 4.1 claims as a campaign (`ieds campaign paper`): the four controller
# modes on both scenarios over ROS 2 (lockstep, the plant node), the PD-HCI steady state again
# through the whole CAN path (sim-can), verdicts as docs/results.md predicts them.
#
# Limits on the paper's numbers are references to PAPER_SECTION_4_1 ({paper: MODE, factor: F}),
# never typed again. The uncontrolled steady state is the transmission-error and flux-harmonic
# fit (a calibration regression, not an agreement); every controlled case is a prediction.
# The motor-speed claim of PD-HCI (0.10 % -> 0.03 %) is not met by our model and is written as
# an expected failure (docs/results.md, "Motor speed fluctuation under PD").
name: paper
description: >
  Mo et al. (Processes 2026, 14, 1929) Section 4.1: steady state at 3000 rpm / 40 N·m
  (Figure 17) and the 40 -> -40 N·m load reversal (Figure 18), controller modes none, PD, HCI
  and PD-HCI, metrics from the bags; limits from the paper's values.
defaults:
  profile: sim
  mode: lockstep
  parameter_set: paper
cases:
  # --- steady state, 3000 rpm / 40 N·m (2.0-2.5 s; THD 2.0-2.05 s) -------------------------
  - id: steady-none
    description: >
      Uncontrolled baseline (fitted: calibration regression): torque and motor-speed
      fluctuation within 20 %, i_a THD within 10 % of the paper's uncontrolled values.
    scenario: steady_3000rpm_40Nm
    controller: none
    expect:
      metrics:
        torque_fluctuation_pct: {min: {paper: none, factor: 0.8}, max: {paper: none, factor: 1.2}}
        speed_fluctuation_pct: {min: {paper: none, factor: 0.8}, max: {paper: none, factor: 1.2}}
        thd_pct: {min: {paper: none, factor: 0.9}, max: {paper: none, factor: 1.1}}
  - id: steady-pd
    description: >
      PD alone (predicted): the PD acts on the torsional modes, so it alone brings the
      half-shaft torque fluctuation to the paper's PD-HCI value.
    scenario: steady_3000rpm_40Nm
    controller: pd
    expect:
      metrics:
        torque_fluctuation_pct: {max: {paper: pd-hci}}
  - id: steady-hci
    description: >
      HCI alone (predicted): the 5th/7th current injection brings the i_a THD below the
      paper's PD-HCI value.
    scenario: steady_3000rpm_40Nm
    controller: hci
    expect:
      metrics:
        thd_pct: {max: {paper: pd-hci}}
  - id: steady-pd-hci
    description: >
      PD-HCI (predicted): half-shaft torque fluctuation and i_a THD at or below the paper's
      PD-HCI values (3.11 -> 1.96 %, 8.69 -> 1.77 %).
    scenario: steady_3000rpm_40Nm
    controller: pd-hci
    expect:
      metrics:
        torque_fluctuation_pct: {max: {paper: pd-hci}}
        thd_pct: {max: {paper: pd-hci}}
  - id: steady-pd-hci-speed
    description: >
      PD-HCI motor speed fluctuation (the paper: 0.10 -> 0.03 %), on the same run as
      steady-pd-hci.
    scenario: steady_3000rpm_40Nm
    controller: pd-hci
    expect_fail: >
      docs/results.md, Motor speed fluctuation under PD: the paper's PD amplifies the motor
      pinion's once-per-revolution line (50 Hz, next to mode 2); our motor speed fluctuation
      rises instead of falling by 70 %
    expect:
      metrics:
        speed_fluctuation_pct: {max: {paper: pd-hci}}
  # --- load reversal 40 -> -40 N·m at 3 s ---------------------------------------------------
  - id: reversal-none
    description: >
      Uncontrolled (predicted): the torsional oscillation after the step is poorly damped
      (settling at least half the paper's 1.5 s) and the reverse half-shaft torque peak is
      large (at least half the paper's -1200 N·m).
    scenario: load_reversal
    controller: none
    expect:
      metrics:
        settling_time_torque_s: {min: {paper: none, factor: 0.5}}
        settling_time_speed_s: {min: {paper: none, factor: 0.5}}
        half_shaft_torque_min_nm: {max: {paper: none, factor: 0.5}}
  - id: reversal-pd
    description: >
      PD alone (predicted): the PD's damping of the first torsional mode settles torque and
      speed oscillation within the paper's PD-HCI 0.25 s.
    scenario: load_reversal
    controller: pd
    expect:
      metrics:
        settling_time_torque_s: {max: {paper: pd-hci}}
        settling_time_speed_s: {max: {paper: pd-hci}}
  - id: reversal-hci
    description: >
      HCI alone (predicted): the injection acts above 200 Hz and leaves the 0-20 Hz mode
      undamped (settling as slow as uncontrolled), while it cuts the THD before the step.
    scenario: load_reversal
    controller: hci
    expect:
      metrics:
        settling_time_torque_s: {min: {paper: none, factor: 0.5}}
        settling_time_speed_s: {min: {paper: none, factor: 0.5}}
        thd_pct: {max: {paper: pd-hci}}
  - id: reversal-pd-hci
    description: >
      PD-HCI (predicted): settling of half-shaft torque and speed oscillation within the
      paper's 0.25 s and the reverse half-shaft torque above the paper's PD-HCI -750 N·m
      (absolute speeds differ: docs/results.md, Scenario of Figure 18).
    scenario: load_reversal
    controller: pd-hci
    expect:
      metrics:
        settling_time_torque_s: {max: {paper: pd-hci}}
        settling_time_speed_s: {max: {paper: pd-hci}}
        half_shaft_torque_min_nm: {min: {paper: pd-hci}}
  # --- the whole CAN path ----------------------------------------------------------------------
  - id: simcan-steady-pd-hci
    description: >
      PD-HCI through the CAN bridge and the bench emulator (lockstep, loop-rate torque,
      10 kHz phase currents): the paper's PD-HCI torque and THD values, and the motor speed
      within 3000 +- 10 rpm over the fluctuation window.
    profile: sim-can
    scenario: steady_3000rpm_40Nm
    controller: pd-hci
    expect:
      metrics:
        torque_fluctuation_pct: {max: {paper: pd-hci}}
        thd_pct: {max: {paper: pd-hci}}
      signals:
        - {signal: motor_speed_rpm, from_s: 2.0, to_s: 2.5, min: 2990.0, max: 3010.0}
