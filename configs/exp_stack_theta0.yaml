# Experiment 3 (floor against the initial parameter error): the Theorem-1 law, default stack and
# gains, the Theorem-1 batch's draws of q0 and theta (same seed), and theta_hat0 swept from 0 to
# the nominal parameters (theta is drawn +-20 % around nominal, so |theta_tilde(0)| shrinks from
# |theta| to at most 20 % of it). The theta_hat0 = 0 grid point repeats thm1_fsfb.yaml's runs.
name: exp-stack-theta0
description: Parameter-error floor against the initial parameter error (Theorem-1 law, default stack)
seed: 0
n_samples: 512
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
  theta_hat0:
    grid:
      - [0.0, 0.0, 0.0, 0.0, 0.0]
      - [1.7365, 0.098, 0.121, 2.65, 0.55]
      - [3.1257, 0.1764, 0.2178, 4.77, 0.99]
      - [3.473, 0.196, 0.242, 5.3, 1.1]
  theta: {relative_uniform: 0.2}
solver: {rtol: 1.0e-6, atol: 1.0e-8, max_steps: 100000}
# the folder's role in `clx report` (clx/report/_roles.py)
report: {experiment: stack, variable: theta_hat0, label: theta_hat0 sweep}
