# Theorem 1: full-state feedback, gradient + concurrent learning.
# 4096 randomized runs: initial joint errors +-0.5 rad, true plant parameters +-20 % around nominal.
name: thm1-fsfb
description: Theorem 1 (FSFB, gradient + CL) over random initial errors and plants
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
sampling:
  q0: {uniform: [-0.5, 0.5]}
  theta_hat0: 0.0
  theta: {relative_uniform: 0.2}
solver: {rtol: 1.0e-6, atol: 1.0e-8, max_steps: 100000}
# the folder's role in `clx report` (clx/report/_roles.py)
report: {experiment: rates, claim: thm1, label: thm1 default}
