name: region-fsfb-saturated
description: R*(kn1) of the thm1 law with the torque limited to 20 N m per joint
seed: 5
n_samples: 72
chunk_size: 72
t1: 10.0
system: {name: two_link_planar}
trajectory: {name: sinusoid_ramp}
controller:
  name: fsfb
  gains:
    alpha: 2.0
    kp: 20.0
    kr: 20.0
    gamma: 5.0
    k_theta: 1.0
    beta: 5.0
    kn1:
      grid: [0.02, 2.0]
    kn2: 0.5
    rho1: [1.0, 1.0]
    rho2: [1.0, 1.0]
stack:
  times:
    linspace: [0.5, 5.0, 20]
  refresh: null
  policy: null
  capacity: null
sampling:
  q0: 0.0
  theta: {relative_uniform: 0.2}
  theta_hat0: 0.0
  dq0: 0.0
  violate_assumption1: false
  q0_relative_to_desired: false
  shell: {e0: 1.0, theta_tilde0: 2.0}
solver: {method: rodas5, rtol: 1.0e-06, atol: 1.0e-08, max_steps: 20000, divergence_bound: 1000000.0,
  lockstep: false, dt0: null}
output:
  n_save: 41
  n_trajectories: 0
  hist_bins: 240
  hist_range: [-14.0, 6.0]
  plots: true
success:
  e_final: 0.01
  theta_tilde_final: null
  attraction: {ball: 0.05, settle_time: null}
actuator: {torque_limit: 20.0}
search: {start: 2.0, r_max: 16.0, bisections: 2, threshold: 0.95, confidence: 0.95, criterion: attracted}
