# Experiment 2 (semi-global region) for the thm3 law: initial joint errors drawn over +-2 rad
# (|e(0)| up to 2.8 rad, read in radius bins) against a sweep of the gain k.
# Otherwise the theorem's default gains and stack.
name: exp-semiglobal-ofb-composite
description: Semi-global region of the thm3 law, success against |e(0)| and k
seed: 2
n_samples: 256
chunk_size: 256
t1: 20.0
system: {name: two_link_planar}
trajectory: {name: sinusoid_ramp}
controller:
  name: ofb_composite
  gains: {ks: 20.0, alpha1: 2.0, alpha2: 1.0, alpha3: 1.0, P0: 5.0, k_theta: 1.0, beta: 5.0, k: {grid: [2.0, 5.0, 20.0, 50.0]}}
stack:
  times: {linspace: [0.5, 5.0, 20]}
sampling:
  q0: {uniform: [-2.0, 2.0]}
  theta_hat0: 0.0
  theta: {relative_uniform: 0.2}
solver: {rtol: 1.0e-6, atol: 1.0e-8, max_steps: 200000}
# the folder's role in `clx report` (clx/report/_roles.py)
report: {experiment: semiglobal, claim: thm3, label: "semi-global OFB composite (k)"}
