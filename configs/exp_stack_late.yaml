# Experiment 3 (stack placement), late, 20 instants in 10-15 s, after the transient.
# Theorem-1 law and gains, same batch as thm1_fsfb.yaml; only the recording instants differ.
name: exp-stack-late
description: "Stack placement late (20 instants in 10-15 s, after the transient), Theorem-1 law"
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
  times: {linspace: [10.0, 15.0, 20]}
sampling:
  q0: {uniform: [-0.5, 0.5]}
  theta_hat0: 0.0
  theta: {relative_uniform: 0.2}
solver: {rtol: 1.0e-6, atol: 1.0e-8, max_steps: 100000}
# the folder's role in `clx report` (clx/report/_roles.py)
report: {experiment: stack, variable: placement, label: "late (10-15 s)"}
