# A user's own concurrent-learning law (examples/memory_cl.py): the stack sum is replaced by an
# integral memory with forgetting (Kreisselmeier 1977; Roy, Bhasin and Kar 2018).
#   clx run examples/memory_cl.yaml
# The multi-sine's phases are sampled per run (excitation is what parameter convergence depends
# on); the forgetting rate is drawn per run, like any gain.
name: user-memory-cl
description: CL with an integral memory (user law) on the two-link planar arm, multi-sine trajectory
seed: 0
n_samples: 16
chunk_size: 16
t1: 10.0
system: {name: two_link_planar}
trajectory:
  name: multi_sine
  amplitude: [[0.5, 0.3], [0.6, 0.3]]
  frequency: [[1.0, 2.3], [1.3, 3.1]]
  phase: {uniform: [-3.141592654, 3.141592654]}
controller:
  module: memory_cl.py
  name: MemoryCL
  gains: {alpha: 2.0, kp: 20.0, kr: 20.0, gamma: 5.0, k_theta: 1.0, forgetting: {log_uniform: [0.1, 1.0]}, beta: 5.0}
stack:
  times: {linspace: [0.5, 5.0, 20]}   # recorded by the simulation, not used by this law
sampling:
  q0: {uniform: [-0.1, 0.1]}
  theta_hat0: 0.0
  theta: {relative_uniform: 0.2}
solver: {rtol: 1.0e-6, atol: 1.0e-8, max_steps: 100000}
