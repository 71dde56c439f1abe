# What the 20 robustness configs (configs/exp_robust_<input>_<law>.yaml) share: the batch of
# configs/thm1_fsfb.yaml (seed, sampling, horizon, stack, solver). Not a config by itself: a law
# file (robust/<law>.yaml) extends it, and each robustness config extends a law file.
seed: 0
n_samples: 256
chunk_size: 1024
t1: 30.0
system: {name: two_link_planar}
trajectory: {name: sinusoid_ramp}
stack:
  times: {linspace: [0.5, 5.0, 20]}
sampling:
  q0: {uniform: [-0.5, 0.5]}
  theta_hat0: 0.0
  theta: {relative_uniform: 0.2}
solver: {rtol: 1.0e-6, atol: 1.0e-8, max_steps: 100000}
report: {experiment: robustness}
