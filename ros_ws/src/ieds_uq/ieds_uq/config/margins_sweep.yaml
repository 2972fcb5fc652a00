# Analysis only (no closed-loop runs, ~15 ms a sample): the stiffness/damping part of the
# paper's question at a Sobol-grade size. Modes, critical speeds, 2-DOF damping and the PD
# loop's margins with the gains held at nominal; load and backlash do not enter these outputs.
#   ieds sweep ros_ws/src/ieds_uq/ieds_uq/config/margins_sweep.yaml --out bags/sweep/margins
name: margins
description: >
  Shaft stiffness (motor, intermediate, half shafts, tyres) and half-shaft damping around the
  paper set; modal and 2-DOF outputs with the PD gains held at nominal.
model: ieds
params: paper
outputs: [modes, critical_speeds, control]
sampler: {method: saltelli, samples: 512, seed: 7, second_order: false}
parameters:
  drivetrain.k_a: {dist: uniform, low: 0.9, high: 1.1, relative: true}
  drivetrain.c_a: {dist: uniform, low: 0.7, high: 1.3, relative: true}
  drivetrain.k_w: {dist: uniform, low: 0.8, high: 1.2, relative: true}
  drivetrain.k_mot: {dist: uniform, low: 0.9, high: 1.1, relative: true}
  drivetrain.k_mid: {dist: uniform, low: 0.9, high: 1.1, relative: true}
limits:
  cl_zeta: {min: 0.9}
  phase_margin_deg: {min: 45.0}
  delay_margin_ms: {min: 4.0}
