# Robustness (SPEC section 7): sensor noise on q (band-limited, 30 rad/s cutoff), RMS per joint in rad, over a grid of levels (0 = the exact loop).
# Levels fixed before any run; the other robustness inputs are off.
extends: robust/icl.yaml
name: exp-robust-noise-icl
description: Robustness of the ICL law to sensor noise on q
perturbation:
  noise_rms: {grid: [0.0, 0.0001, 0.001, 0.01]}
report: {variable: noise_rms}
