# Baseline: acceleration-based concurrent learning (Chowdhary and Johnson 2011's setting) with
# their singular-value-maximizing selection: the stack holds (Y(q, q', q''), tau) pairs from the
# measured acceleration and the raw torque, chosen online among candidate instants every 0.1 s
# until 10 s (20 slots). FSFB torque and gradient term. Same gains and batch as thm1_fsfb.yaml.
name: baseline-accel-cl
description: Baseline, acceleration-based CL with singular-value-maximizing selection, on the Theorem-1 batch
seed: 0
n_samples: 4096
chunk_size: 1024
t1: 30.0
system: {name: two_link_planar}
trajectory: {name: sinusoid_ramp}
controller:
  name: accel_cl
  gains: {alpha: 2.0, kp: 20.0, kr: 20.0, gamma: 5.0, k_theta: 1.0, beta: 5.0}
stack:
  times: {linspace: [0.1, 10.0, 100]}
  policy: {name: singular_value_max}
  capacity: 20
sampling:
  q0: {uniform: [-0.5, 0.5]}
  theta_hat0: 0.0
  theta: {relative_uniform: 0.2}
solver: {rtol: 1.0e-6, atol: 1.0e-8, max_steps: 100000}
# the folder's role in `clx report` (clx/report/_roles.py)
report: {experiment: baseline, label: "acceleration CL, singular-value-max selection"}
