# Robustness (SPEC section 7): bounded torque disturbance (band-limited, 5 rad/s cutoff), |d_j| <= d_max in N m, over a grid of levels (0 = the exact loop).
# The OFB gradient law of configs/thm2_ofb_gradient.yaml with its gains, stack and random batch; 256 runs per level.
# Levels fixed before any run; the other robustness inputs are off.
name: exp-robust-disturbance-ofb-gradient
description: Robustness of the OFB gradient law to bounded torque disturbance
seed: 0
n_samples: 256
chunk_size: 1024
t1: 30.0
system: {name: two_link_planar}
trajectory: {name: sinusoid_ramp}
controller:
  name: ofb_gradient
  gains: {k: 5.0, ks: 20.0, alpha1: 2.0, alpha2: 1.0, alpha3: 1.0, gamma: 5.0, k_theta: 1.0, beta: 5.0}
stack:
  times: {linspace: [0.5, 5.0, 20]}
sampling:
  q0: {uniform: [-0.5, 0.5]}
  theta_hat0: 0.0
  theta: {relative_uniform: 0.2}
solver: {rtol: 1.0e-6, atol: 1.0e-8, max_steps: 100000}
perturbation:
  disturbance_max: {grid: [0.0, 0.1, 1.0, 5.0]}
