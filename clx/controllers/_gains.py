"""Output-feedback gains built to satisfy their theorem's conditions (``from_gain_conditions``).

The conditions themselves, (kn01)-(kn04), (gradGains0)/(gradGains), (compGains0)/(compGains), live
in ``clx.controllers._conditions``; ``rho3_bar`` is the sup of ``rho_3(|z(t_i)|)`` over the stack instants,
which a user bounds like ``rho_3`` (a number, or polynomial coefficients with ``z_bound``).
"""

import numpy as np

from ._conditions import (
    StackConstants as StackConstants,
    damping_lower_bounds as damping_lower_bounds,
    ofb_gains as ofb_gains,
)
from ._paper_laws import OFBComposite, OFBGradient
from ..stacks._stack import Stack
from ..systems._system import inertia_bounds


def from_gain_conditions(cls, system, trajectory, stack: Stack, *, rho3_bar, rho4, rho3=None, z_bound=None,
                         margin: float = 10.0, kn2=None, kn3=None, kn4=None, **gains):
    """Build an ``OFBGradient`` or ``OFBComposite`` whose ``k``, ``K_s`` satisfy its theorem's gain
    conditions. Damping gains default to ``margin`` times their lower bounds ("``>>``");
    ``m1``, ``N``, ``lambda_d`` and ``lambda_min`` are computed from the system and the stack."""
    if cls not in (OFBGradient, OFBComposite):
        raise ValueError(f"gain conditions are defined for OFBGradient and OFBComposite, not {cls}")
    if "k" in gains or "ks" in gains:
        raise ValueError("k and ks are computed from the conditions; do not pass them")
    base = cls(**gains)
    alphas = [float(np.min(np.asarray(getattr(base, a)))) for a in ("alpha1", "alpha2", "alpha3")]
    k_theta = float(base.k_theta)
    consts = StackConstants.of(system, trajectory, stack, base.filter_gain())
    lows = damping_lower_bounds(k_theta=k_theta, lambda_min=consts.lambda_min, alphas=alphas)
    kn2 = margin * lows["kn2"] if kn2 is None else kn2
    kn3 = margin * lows["kn3"] if kn3 is None else kn3
    composite = cls is OFBComposite
    if composite:
        kn4 = margin * lows["kn4"] if kn4 is None else kn4
        if rho3 is None:
            rho3 = rho3_bar
    m1, _ = inertia_bounds(system)
    k, ks = ofb_gains(
        m1=m1, alpha2=alphas[1], k_theta=k_theta, stack_size=consts.size, lambda_d=consts.lambda_d,
        rho3_bar=rho3_bar, rho4=rho4, kn2=kn2, kn3=kn3, kn4=kn4 if composite else None,
        rho3=rho3 if composite else None, z_bound=z_bound,
    )
    return cls(k=k, ks=ks, **gains)
