# Robustness (SPEC section 7): bounded torque disturbance (band-limited, 5 rad/s cutoff), |d_j| <= d_max in N m, over a grid of levels (0 = the exact loop).
# Levels fixed before any run; the other robustness inputs are off.
extends: robust/icl.yaml
name: exp-robust-disturbance-icl
description: Robustness of the ICL law to bounded torque disturbance
perturbation:
  disturbance_max: {grid: [0.0, 0.1, 1.0, 5.0]}
report: {variable: disturbance_max}
