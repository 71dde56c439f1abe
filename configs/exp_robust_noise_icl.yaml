# Robustness (SPEC section 7): sensor noise on q (band-limited, 30 rad/s cutoff), RMS per joint in rad, over a grid of levels (0 = the exact loop).
# The ICL law of configs/baseline_icl.yaml with its gains, stack and random batch; 256 runs per level.
# Levels fixed before any run; the other robustness inputs are off.
name: exp-robust-noise-icl
description: Robustness of the ICL law to sensor noise on q
seed: 0
n_samples: 256
chunk_size: 1024
t1: 30.0
system: {name: two_link_planar}
trajectory: {name: sinusoid_ramp}
controller:
  name: icl
  gains: {alpha: 2.0, kp: 20.0, kr: 20.0, gamma: 5.0, k_theta: 1.0, beta: 5.0}
stack:
  times: {linspace: [0.5, 5.0, 20]}
sampling:
  q0: {uniform: [-0.5, 0.5]}
  theta_hat0: 0.0
  theta: {relative_uniform: 0.2}
solver: {rtol: 1.0e-6, atol: 1.0e-8, max_steps: 100000}
perturbation:
  noise_rms: {grid: [0.0, 0.0001, 0.001, 0.01]}
