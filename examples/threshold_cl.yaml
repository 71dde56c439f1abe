# A published-style CL law with online data selection and a discrete-time loop (examples/threshold_cl.py):
#   clx run examples/threshold_cl.yaml
# The stack keeps a candidate (checked at every 5-ms step from 0.5 to 5 s) whose regressor's
# smallest singular value, torque and distance to the stored ones pass the thresholds, and stops
# once lambda_min(sum Y_i^T Y_i) >= 1; the loop is forward Euler at 5 ms. On that loop the CL
# gain is bounded by Euler's stability, dt beta k_theta lambda_max(sum Y_i^T Y_i) < 2: with
# k_theta = 1 and candidates from the first step (where q'' is large) the runs diverge.
name: threshold-cl
description: actual-state-regressor CL law, threshold/novelty stack with a lambda_min stop, Euler at 5 ms
seed: 0
n_samples: 32
chunk_size: 32
t1: 8.0
system: {name: two_link_planar}
trajectory: {name: sinusoid_ramp}
controller:
  module: threshold_cl.py
  name: ThresholdCL
  gains: {lam: 5.0, kd: 20.0, beta: 2.0, k_theta: 0.3, filter_beta: 5.0}
stack:
  times: {linspace: [0.5, 5.0, 901]}
  policy: {name: threshold_novelty, sigma_min: 0.05, torque_min: 0.1, distance_min: 1.0, lambda_stop: 1.0}
  capacity: 30
sampling:
  q0: {uniform: [-0.3, 0.3]}
  q0_relative_to_desired: true
  theta: {relative_uniform: 0.2}
solver: {method: euler, dt0: 0.005}
output: {n_save: 81}
