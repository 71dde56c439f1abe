# The ICL law of configs/baseline_icl.yaml with its gains, stack and random batch; 256 runs per level.
extends: base.yaml
controller:
  name: icl
  gains: {alpha: 2.0, kp: 20.0, kr: 20.0, gamma: 5.0, k_theta: 1.0, beta: 5.0}
report: {label: ICL}
