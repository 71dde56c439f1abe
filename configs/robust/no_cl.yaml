# The no CL law of configs/baseline_no_cl.yaml with its gains, stack and random batch; 256 runs per level.
extends: base.yaml
controller:
  name: no_cl
  gains: {alpha: 2.0, kp: 20.0, kr: 20.0, gamma: 5.0, beta: 5.0}
report: {label: no CL}
