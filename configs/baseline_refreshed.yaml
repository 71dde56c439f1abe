# Baseline (SPEC 3, labelled extension): the Theorem-1 law with a refreshed stack: every 5 s a new
# window of the 20 instants (0.5..5 s shifted by the period) is recorded and replaces the old one
# once complete. Same gains and batch as thm1_fsfb.yaml.
name: baseline-refreshed
description: Baseline, Theorem-1 law with a refreshed stack (period 5 s), on the Theorem-1 batch
seed: 0
n_samples: 4096
chunk_size: 1024
t1: 30.0
system: {name: two_link_planar}
trajectory: {name: sinusoid_ramp}
controller:
  name: fsfb
  gains: {alpha: 2.0, kp: 20.0, kr: 20.0, gamma: 5.0, k_theta: 1.0, beta: 5.0}
stack:
  times: {linspace: [0.5, 5.0, 20]}
  refresh: {period: 5.0}
sampling:
  q0: {uniform: [-0.5, 0.5]}
  theta_hat0: 0.0
  theta: {relative_uniform: 0.2}
solver: {rtol: 1.0e-6, atol: 1.0e-8, max_steps: 100000}
# the folder's role in `clx report` (clx/report/_roles.py)
report: {experiment: baseline, label: "refreshed stack (5 s)", variable: refresh}
