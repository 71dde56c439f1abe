# The same search with saturated actuators (|tau_j| <= 20 N m): a boundary that any real arm has.
# Issue 27: the semi-global region of the thm1 law measured to its edge. Per gain kn1 (with kn2 at
# twice its (kn02) bound, so every grid point is inside Theorem 1's gain conditions), the radius
# search finds the largest |e(0)| shell from which 72 of 72 runs (clx.stats.smallest_clearing_batch:
# the fewest that can clear 0.95 at 95 %) are attracted: |e(t)| <= 0.05 rad for t >= t1 / 2.
# Rodas5: kn2 inside (kn02) makes the damping k_n2 (k_theta N lambda_d rho1_bar)^2 ~ 4e3 (1 + |x|)^2, stiff
# for the explicit part of the default IMEX solver (17 of 72 runs at |e(0)| = 0.5 ran out of steps).
# Initial errors on shells |e(0)| = R (directions uniform), |theta_tilde(0)| = 2 (theta_hat0 on a shell
# about each run's plant, instead of theta_hat0 = 0, which pins it at |theta|).
name: region-fsfb-saturated
description: R*(kn1) of the thm1 law with the torque limited to 20 N m per joint
seed: 5
n_samples: 72
t1: 10.0
system: {name: two_link_planar}
trajectory: {name: sinusoid_ramp}
controller:
  name: fsfb
  gains: {alpha: 2.0, kp: 20.0, kr: 20.0, gamma: 5.0, k_theta: 1.0, beta: 5.0, kn2: 0.5,
          kn1: {grid: [0.02, 2.0]}}
stack:
  times: {linspace: [0.5, 5.0, 20]}
sampling:
  theta: {relative_uniform: 0.2}
  shell: {e0: 1.0, theta_tilde0: 2.0}
success:
  attraction: {ball: 0.05}
actuator: {torque_limit: 20.0}
search: {start: 2.0, r_max: 16.0, bisections: 2, threshold: 0.95, confidence: 0.95, criterion: attracted}
solver: {method: rodas5, rtol: 1.0e-6, atol: 1.0e-8, max_steps: 20000}
output: {n_save: 41, n_trajectories: 0}
