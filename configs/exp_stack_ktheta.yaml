# Experiment 3 (floor against k_theta and the initial error): the Theorem-1 law, default stack,
# k_theta swept; initial joint errors drawn over +-1.5 rad so the floor can be read against |e(0)|.
name: exp-stack-ktheta
description: Parameter-error floor against k_theta and |e(0)| (Theorem-1 law, default stack)
seed: 1
n_samples: 512
chunk_size: 512
t1: 30.0
system: {name: two_link_planar}
trajectory: {name: sinusoid_ramp}
controller:
  name: fsfb
  gains: {alpha: 2.0, kp: 20.0, kr: 20.0, gamma: 5.0, k_theta: {grid: [0.1, 0.3, 1.0, 3.0]}, beta: 5.0}
stack:
  times: {linspace: [0.5, 5.0, 20]}
sampling:
  q0: {uniform: [-1.5, 1.5]}
  theta_hat0: 0.0
  theta: {relative_uniform: 0.2}
solver: {rtol: 1.0e-6, atol: 1.0e-8, max_steps: 200000}
# the folder's role in `clx report` (clx/report/_roles.py)
report: {experiment: stack, variable: k_theta, label: k_theta sweep}
