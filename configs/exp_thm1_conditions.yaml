# Theorem 1 inside its hypotheses: damping gains at 10x the lower bounds of (kn01) and (kn02)
# (the library's reading of ">>", as in clx.controllers.from_gain_conditions):
#   (kn01) k_n1 > 1 / (4 min(alpha kp, kr)) = 1/80 = 0.0125        -> k_n1 = 0.125
#   (kn02) k_n2 > 1 / (4 k_theta lambda_min), lambda_min = 1.0487  -> k_n2 = 2.384
# (lambda_min of the default stack, 20 instants in 0.5-5 s, beta = 5; it depends on the desired
# trajectory only). Bounding functions rho1 = rho2 = 1 + |x| (the library default). The k_n2
# term makes v_r ~ 2e4 * rho1_bar^2: the arm's velocity mode reaches -1.2e5 1/s, which holds an
# explicit solver to ~2e5 steps per simulated second (Tsit5: ~4e6 steps for t1 = 20). The
# "rodas5" solver linearises the whole loop each step (1,500-2,000 steps for t1 = 20; issue 9), so this
# batch runs at full size: 1024 runs in 42 s on 2 cores, every one ok ("kencarp5_arm", which takes
# only the arm's block implicitly: 370 s, 16 runs stalled at max_steps).
# t1 = 200 s: the theorem's own rate here is gamma / (2 lambda2) = 0.047 1/s, so its envelope falls to
# the level |y| settles at (the parameter floor) only at the reveal time, 121-198 s over 256 runs of
# this config at t1 = 100 s; a shorter horizon cannot show (th01) failing through its envelope.
name: exp-thm1-conditions
description: Theorem 1 with damping gains satisfying (kn01)/(kn02) (10x their lower bounds)
seed: 0
n_samples: 1024
chunk_size: 256
t1: 200.0
# 1001 saves (every 0.2 s): the decay phase (|y| falls ~2 decades at ~1.3 1/s) needs points to be fitted
output: {n_save: 1001, lyapunov: true}
system: {name: two_link_planar}
trajectory: {name: sinusoid_ramp}
controller:
  name: fsfb
  gains: {alpha: 2.0, kp: 20.0, kr: 20.0, gamma: 5.0, k_theta: 1.0, beta: 5.0, kn1: 0.125, kn2: 2.384}
stack:
  times: {linspace: [0.5, 5.0, 20]}
sampling:
  q0: {uniform: [-0.5, 0.5]}
  theta_hat0: 0.0
  theta: {relative_uniform: 0.2}
# max_steps 50,000 per segment (half the default): a run needs 1,500-2,000 steps in all, so a draw
# that stalled would be flagged (status max_steps) without holding the batch to 100,000 iterations.
solver: {method: rodas5, rtol: 1.0e-6, atol: 1.0e-8, max_steps: 50000}
# the folder's role in `clx report` (clx/report/_roles.py)
report: {experiment: rates, claim: thm1, label: "thm1 inside (kn01)/(kn02)", in_hypotheses: true}
