# Baseline (SPEC 6): the Theorem-1 law without concurrent learning (DCAL-style gradient law,
# desired regressor), i.e. k_theta = 0. Same seed, n_samples, sampling and t1 as thm1_fsfb.yaml:
# the same batch of initial conditions and plants.
name: baseline-no-cl
description: Baseline, gradient law without CL (k_theta = 0), on the Theorem-1 batch
seed: 0
n_samples: 4096
chunk_size: 1024
t1: 30.0
system: {name: two_link_planar}
trajectory: {name: sinusoid_ramp}
controller:
  name: no_cl
  gains: {alpha: 2.0, kp: 20.0, kr: 20.0, gamma: 5.0, beta: 5.0}
stack:
  times: {linspace: [0.5, 5.0, 20]}
sampling:
  q0: {uniform: [-0.5, 0.5]}
  theta_hat0: 0.0
  theta: {relative_uniform: 0.2}
solver: {rtol: 1.0e-6, atol: 1.0e-8, max_steps: 100000}
# the folder's role in `clx report` (clx/report/_roles.py)
report: {experiment: baseline, label: "no CL (k_theta = 0)"}
