# Bench emulator configuration of the reference "bench" data set (docs/bags.md, "Reference bench
# data set"): a bench that is not the model. Plant perturbations (inertia, stiffness) are set
# with plant_scales (bridge_node) or --scale (ieds bench-emulator); this file holds the
# sensors, the bus and the timing. Times in ms.
emulator:
  latency_ms: 0.3             # feedback: end of the sampled period -> frame on the bus
  jitter_ms: 0.2              # plus uniform 0..0.2 ms per frame
  command_latency_ms: 0.2     # command frame received -> applied by the MC/dyno
  drop_rate: 0.001            # 0.1 % of the feedback frames lost (counters show the gaps)
  noise:                      # Gaussian sensor noise, 1 sigma
    motor_speed_radps: 0.02   # encoder speed (0.19 rpm)
    wheel_speed_radps: 0.005
    te_nm: 0.2                # the MC's torque estimate
    dyn_shaft_torque_nm: 1.0  # strain-gauge torque flange, half shafts
    phase_current_a: 0.1      # current sensors
  bias:
    dyn_shaft_torque_nm: 5.0  # torque-sensor offset (Section 4.2 removes it)
  seed: 20240607
