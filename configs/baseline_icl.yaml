# Baseline (SPEC 6): concurrent learning with the actual-state filtered regressor Y_f(t_i)
# recorded online from measured q, q' (integral CL, Parikh, Kamalapurkar, Dixon 2019), FSFB torque.
# Same gains, stack instants and batch as thm1_fsfb.yaml.
name: baseline-icl
description: Baseline, integral-CL-style stack (actual-state filtered regressor), on the Theorem-1 batch
seed: 0
n_samples: 4096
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
# the folder's role in `clx report` (clx/report/_roles.py)
report: {experiment: baseline, label: "integral-CL stack (Y_f)"}
