# Robustness (SPEC section 7): slow plant-parameter drift theta (1 + delta sin(0.1 t + phi)), over a grid of levels (0 = the exact loop).
# Levels fixed before any run; the other robustness inputs are off.
extends: robust/ofb_composite.yaml
name: exp-robust-drift-ofb-composite
description: Robustness of the OFB composite law to slow plant-parameter drift
perturbation:
  drift: {grid: [0.0, 0.01, 0.05, 0.2]}
report: {variable: drift}
