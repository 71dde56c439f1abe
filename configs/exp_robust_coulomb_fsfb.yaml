# Robustness (SPEC section 7): unmodelled Coulomb friction F_c tanh(q'/0.05) in N m, over a grid of levels (0 = the exact loop).
# Levels fixed before any run; the other robustness inputs are off.
extends: robust/fsfb.yaml
name: exp-robust-coulomb-fsfb
description: Robustness of the FSFB law to unmodelled Coulomb friction F_c tanh(q'/0.05) in N m
perturbation:
  coulomb: {grid: [0.0, 0.1, 0.5, 2.0]}
report: {variable: coulomb}
