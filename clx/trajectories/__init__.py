"""Desired trajectories."""

from ._trajectory import (
    AbstractTrajectory as AbstractTrajectory,
    MultiSine as MultiSine,
    SinusoidRamp as SinusoidRamp,
    time_derivatives as time_derivatives,
)
