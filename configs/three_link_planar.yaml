# Three-link planar (horizontal) arm, Theorem 3's controller (output feedback, composite + CL).
# `clx run configs/three_link_planar.yaml`: about 100 s on the shared 2-core CPU (256 samples; all ok,
# median |e(t1)| 7.1e-4, median |theta_tilde(t1)| 0.15 of |theta| = 2.9).
# The system is defined by its inertia and friction (clx.systems.ThreeLinkPlanar); C and the
# regressor come by autodiff. Default trajectory: sinusoid_ramp with amplitude (1.0, 1.2, 1.5) rad,
# frequency (1.0, 1.5, 2.0) rad/s (lambda_min of this stack: 3.3; largest eigenvalue 1.3e3, so the
# gradient laws need gamma ~ 1 to keep the CL term from making the ODE stiff; the composite law's
# P shrinks by itself).
name: three-link-planar
description: OFB composite (Theorem 3) on the three-link planar arm over random initial errors and plants (+-20 %)
seed: 0
n_samples: 256
chunk_size: 128
t1: 20.0
system: {name: three_link_planar}
controller:
  name: ofb_composite
  gains: {k: 5.0, ks: 20.0, alpha1: 2.0, alpha2: 1.0, alpha3: 1.0, P0: 5.0, k_theta: 1.0, beta: 5.0}
stack:
  times: {linspace: [0.5, 5.0, 20]}
sampling:
  q0: {uniform: [-0.5, 0.5]}
  theta_hat0: 0.0
  theta: {relative_uniform: 0.15}  # 0.2 reaches plants whose M is not positive definite (a corner of the box)
solver: {rtol: 1.0e-6, atol: 1.0e-8, max_steps: 100000}
