# PD-HCI controller defaults (ieds_controller/controller_config.py validates every key; units in
# the names). ROS 2 parameter-file layout: the rclpy node loads this file with --params-file and
# the offline runner with load_controller_config(). ROS parameters cannot be null: "derive from
# the plant" is written 0 (or -1 where 0 is meaningful).
/controller_node:
  ros__parameters:
    mode: pd-hci               # none | pd | hci | pd-hci
    loop_period_s: 0.001       # 1 kHz supervisory loop
    plant_model: kinematic     # 2-DOF reduction for the synthesis: kinematic (base-radius ratio,
                               # what the plant's dynamics use) | tooth (ig = 8.5) | table5
    torque_limit_nm: 0.0       # |T_ref| limit; 0: motor.torque_max_nm (180 N·m)
    pd:                        # PD pole placement (paper Section 3.2)
      gain: 1.5                # Gain on the wheel angular acceleration [N·m per rad/s²]
      zeta: 1.0                # target damping ratio
      omega_rad_s: 0.0         # target natural frequency; 0: the plant's wn
      derivative_on: error     # error: (Kp + Kd s) e as the paper | feedback: e without the
                               # feed-forward part | measurement: -Gain a only (pd.py)
      accel_cutoff_hz: 100.0   # acceleration/jerk estimator, 3rd-order Butterworth
      deriv_cutoff_hz: 60.0    # derivative filter s/(tau s + 1) on T_target (pd.py)
      variant: paper           # paper | order_notch: the measured speed through a notch that follows
                               # notch_order x the motor rotation (docs/results.md, "PD and the
                               # motor speed"): keeps the in-band damping, not the 1x penalty
      notch_order: 1.0         # rotation order of the notch (1: the motor pinion's runout)
      notch_zeta: 0.3          # damping of the notch poles (width ~ 2 zeta f0)
    hci:                       # 5th/7th harmonic current injection (paper Section 3.1)
      mode: suppress           # suppress (references 0: THD) | ripple (cancel 6th-order torque)
      bandwidth_hz: 5.0        # crossover of the frame current loops (robust choice, see
                               # ieds_controller/hci.py; converges in ~0.15 s)
      decoupling: exact        # exact (L0 and the 5th-7th saliency coupling) | paper | none
      coupling_input: estimate # estimate (regulator state) | measured (unstable, for comparison)
      inner_loop_resistance_ohm: -1.0  # inverter loop seen as R; -1: 2 pi f_bw (Ld+Lq)/2
      lpf_hz: 0.0              # extraction LPF assumed; 0: inverter.harmonic_lpf_hz
      lpf_order: 2             # 1 or 2 cascaded first-order stages (the plant: 2), margins
      voltage_limit_v: 0.0     # |u5| + |u7| limit; 0: headroom Vdc/sqrt(3) - |u_fund(i_dq)|
                               # (no i_dq given: (1 - voltage_margin) Vdc/sqrt(3))
      emf_feedforward: false   # add the PM-harmonic EMF from the plant parameters
      enable_rpm: 600.0        # run above this speed (10 % hysteresis)
      fade_s: 0.05             # output fade in/out
      ref_filter_hz: 5.0       # i_dq filter for the ripple references
    speed:                     # driver / speed loop giving T_target
      bandwidth_hz: 1.0        # low: it only holds the mean speed
      integral_ratio: 0.25     # PI zero at 0.25 x crossover
      feedback: rigid_body     # rigid_body (does not see the torsional mode) | motor | wheel
      load_feedforward: true   # the dynamometer's commanded load torque
      inertia_feedforward: true
      ref_rate_filter_hz: 1.0  # smooth inertia feed-forward: ramp corners must not kick the PD
      feedback_filter_hz: 20.0 # 2nd-order low-pass of the feedback (drivetrain vibration)
