# Baseline (SPEC 6): classic Slotine-Li adaptive control (actual-state regressor, k_theta = 0).
# Lambda = 2, K_D = 20, Gamma = 5. Same batch as thm1_fsfb.yaml.
name: baseline-slotine-li
description: Baseline, Slotine-Li adaptive control, on the Theorem-1 batch
seed: 0
n_samples: 4096
chunk_size: 1024
t1: 30.0
system: {name: two_link_planar}
trajectory: {name: sinusoid_ramp}
controller:
  name: slotine_li
  gains: {lam: 2.0, kd: 20.0, gamma: 5.0, k_theta: 0.0, beta: 5.0}
stack:
  times: {linspace: [0.5, 5.0, 20]}
sampling:
  q0: {uniform: [-0.5, 0.5]}
  theta_hat0: 0.0
  theta: {relative_uniform: 0.2}
solver: {rtol: 1.0e-6, atol: 1.0e-8, max_steps: 100000}
# the folder's role in `clx report` (clx/report/_roles.py)
report: {experiment: baseline, label: Slotine-Li}
