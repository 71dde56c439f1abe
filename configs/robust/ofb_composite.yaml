# The OFB composite law of configs/thm3_ofb_composite.yaml with its gains, stack and random batch; 256 runs per level.
extends: base.yaml
controller:
  name: ofb_composite
  gains: {k: 5.0, ks: 20.0, alpha1: 2.0, alpha2: 1.0, alpha3: 1.0, P0: 5.0, k_theta: 1.0, beta: 5.0}
report: {label: OFB composite}
