# The paper's open question (Section 5): how far can shaft stiffness, damping, load and backlash
# wander before the resonance speeds, the torque ripple and the controller margin leave their
# nominal values, and which parameter dominates? Ranges (docs/uncertainty.md says why):
# half-shaft stiffness +-10 % (tolerance of the shaft torsional rate in production), half-shaft
# damping +-30 % (structural damping is the least known parameter), load +-25 % (driver demand
# around the 40 N·m operating point), backlash 10-50 um per stage (new to worn gears).
# `make sweep` runs it (Saltelli N = 16: 112 samples, a few minutes on 2 cores).
name: paper_question
description: >
  Half-shaft stiffness and damping, load and backlash of both stages around the paper set, both
  Section 4.1 scenarios, uncontrolled and PD-HCI; PD gains of the 2-DOF margins held at nominal.
model: ieds
params: paper
scenarios: [steady_3000rpm_40Nm, load_reversal]
controllers: [none, pd-hci]
outputs: [modes, critical_speeds, control, metrics]
sampler:
  method: saltelli
  samples: 16
  seed: 2026
  second_order: false
parameters:
  drivetrain.k_a: {dist: uniform, low: 0.9, high: 1.1, relative: true}
  drivetrain.c_a: {dist: uniform, low: 0.7, high: 1.3, relative: true}
  scenario.load_scale: {dist: uniform, low: 0.75, high: 1.25}
  stage1.backlash_um: {dist: uniform, low: 10.0, high: 50.0}
  stage2.backlash_um: {dist: uniform, low: 10.0, high: 50.0}
limits:
  f1_hz: {min: 10.5, max: 12.5}                    # mode 1 within about +-8 % of nominal
  cl_zeta: {min: 0.7}                              # PD keeps the torsional mode well damped
  phase_margin_deg: {min: 30.0}
  steady_3000rpm_40Nm/pd-hci/torque_fluctuation_pct: {max: 2.5}
  load_reversal/pd-hci/settling_time_torque_s: {max: 0.5}
