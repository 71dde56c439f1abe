# Robustness (SPEC section 7): unmodelled Coulomb friction F_c tanh(q'/0.05) in N m, over a grid of levels (0 = the exact loop).
# The no CL law of configs/baseline_no_cl.yaml with its gains, stack and random batch; 256 runs per level.
# Levels fixed before any run; the other robustness inputs are off.
name: exp-robust-coulomb-no-cl
description: Robustness of the no CL law to unmodelled Coulomb friction F_c tanh(q'/0.05) in N m
seed: 0
n_samples: 256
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
perturbation:
  coulomb: {grid: [0.0, 0.1, 0.5, 2.0]}
