# Experiment 2 (semi-global region) for the thm1 law: initial joint errors drawn over +-2 rad
# (|e(0)| up to 2.8 rad, read in radius bins) against a sweep of the gain kn1.
# Otherwise the theorem's default gains and stack.
name: exp-semiglobal-fsfb
description: Semi-global region of the thm1 law, success against |e(0)| and kn1
seed: 2
n_samples: 256
chunk_size: 256
t1: 20.0
system: {name: two_link_planar}
trajectory: {name: sinusoid_ramp}
controller:
  name: fsfb
  gains: {alpha: 2.0, kp: 20.0, kr: 20.0, gamma: 5.0, k_theta: 1.0, beta: 5.0, kn1: {grid: [0.0, 0.125, 1.25, 12.5]}}
stack:
  times: {linspace: [0.5, 5.0, 20]}
sampling:
  q0: {uniform: [-2.0, 2.0]}
  theta_hat0: 0.0
  theta: {relative_uniform: 0.2}
solver: {rtol: 1.0e-6, atol: 1.0e-8, max_steps: 200000}
# the folder's role in `clx report` (clx/report/_roles.py)
report: {experiment: semiglobal, claim: thm1, label: "semi-global FSFB (k_n1)"}
