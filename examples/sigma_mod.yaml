# A user's own adaptive law, defined in a Python file next to this config (examples/sigma_mod.py):
#   clx run examples/sigma_mod.yaml
# `module` is relative to this file, `name` the class (or a factory returning the controller);
# the keys under `gains` are the class's fields, sampled and swept like a built-in's.
# sigma = 0 is the built-in no_cl baseline, sample for sample.
name: user-sigma-mod
description: gradient adaptation with sigma-modification (user law, no CL) on the two-link planar arm
seed: 0
n_samples: 16              # per grid point: 3 x 16 runs
chunk_size: 48
t1: 10.0
system: {name: two_link_planar}
trajectory: {name: sinusoid_ramp}
controller:
  module: sigma_mod.py
  name: SigmaMod
  gains: {alpha: 2.0, kp: 20.0, kr: 20.0, gamma: 5.0, sigma: {grid: [0.0, 0.01, 0.1]}, beta: 5.0}
stack:
  times: {linspace: [0.5, 5.0, 20]}
sampling:
  q0: {uniform: [-0.1, 0.1]}
  theta_hat0: 0.0
  theta: {relative_uniform: 0.2}
solver: {rtol: 1.0e-6, atol: 1.0e-8, max_steps: 100000}
