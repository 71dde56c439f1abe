"""Euler-Lagrange plants."""

from ._arms import (
    ThreeLinkPlanar as ThreeLinkPlanar,
    TwoLinkPlanar as TwoLinkPlanar,
    TwoLinkVertical as TwoLinkVertical,
    three_link_lumped as three_link_lumped,
)
from ._lagrangian import AbstractLagrangianSystem as AbstractLagrangianSystem
from ._lagrangian_system import LagrangianSystem as LagrangianSystem
from ._system import AbstractSystem as AbstractSystem, inertia_bounds as inertia_bounds, theta_jacobian as theta_jacobian
from ._check import check as check
