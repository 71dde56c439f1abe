name: region-ofb-composite
description: R*(k) of the thm3 law, shells in |e(0)|, attraction to a 0.05 rad ball
seed: 5
n_samples: 72
chunk_size: 72
t1: 10.0
system: {name: two_link_planar}
trajectory: {name: sinusoid_ramp}
controller:
  name: ofb_composite
  gains:
    k:
      grid: [5.0, 20.0, 80.0]
    ks: 20.0
    alpha1: 2.0
    alpha2: 1.0
    alpha3: 1.0
    P0: 5.0
    k_theta: 1.0
    beta: 5.0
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
search: {start: 1.0, r_max: 64.0, bisections: 3, threshold: 0.95, confidence: 0.95, criterion: attracted}
