# Issue 27: the semi-global region of the thm3 law measured to its edge, R*(k). Shells in |e(0)|
# (directions uniform) and |theta_tilde(0)| = 2; 72 runs per probe (clx.stats.smallest_clearing_batch);
# attracted: |e(t)| <= 0.05 rad for t >= t1 / 2. The theorem's gain conditions need k of order 3e4 at
# |e(0)| = 0.4 rad (clx/controllers/_predicted_radius.py): every k here lies outside them.
name: region-ofb-composite
description: R*(k) of the thm3 law, shells in |e(0)|, attraction to a 0.05 rad ball
seed: 5
n_samples: 72
t1: 10.0
system: {name: two_link_planar}
trajectory: {name: sinusoid_ramp}
controller:
  name: ofb_composite
  gains: {ks: 20.0, alpha1: 2.0, alpha2: 1.0, alpha3: 1.0, k_theta: 1.0, beta: 5.0, k: {grid: [5.0, 20.0, 80.0]}}
stack:
  times: {linspace: [0.5, 5.0, 20]}
sampling:
  theta: {relative_uniform: 0.2}
  shell: {e0: 1.0, theta_tilde0: 2.0}
success:
  attraction: {ball: 0.05}
search: {start: 1.0, r_max: 64.0, bisections: 3, threshold: 0.95, confidence: 0.95, criterion: attracted}
solver: {method: rodas5, rtol: 1.0e-6, atol: 1.0e-8, max_steps: 20000}
output: {n_save: 41, n_trajectories: 0}
