"""The theorem's radius (issue 27): the bisection on the gain conditions against the conditions
(gradGains0)/(gradGains) solved in closed form for |z(0)|, and Theorem 1's radius-free conditions."""

import math

import numpy as np
import pytest

import clx
from clx.controllers._predicted_radius import predicted_radius

CONSTS = dict(lambda_min=1.05, lambda_d=4.55, stack_size=20, m1=0.146)


def closed_form_thm2(k, ks, alpha1=2.0, alpha2=1.0, alpha3=1.0, k_theta=1.0):
    """(gradGains0)/(gradGains) with rho3 = rho4 = 1 + z, kn2 = 1/(4 k_theta lambda_), kn3 = 1/(4 min alpha)
    at their bare bounds: (1 + z)^2 (kn2 c^2 + kn3) <= alpha2 (k m1 - 1) and 1 + kn2 c^2 (1 + z)^2 <= ks,
    c = k_theta N lambda_d; |e(0)| = z / sqrt(1 + alpha1^2)."""
    kn2 = 1 / (4 * k_theta * CONSTS["lambda_min"])
    kn3 = 1 / (4 * min(alpha1, alpha2, alpha3))
    c2 = (k_theta * CONSTS["stack_size"] * CONSTS["lambda_d"]) ** 2
    z_k = math.sqrt(max(alpha2 * (k * CONSTS["m1"] - 1) / (kn2 * c2 + kn3), 0.0)) - 1
    z_s = math.sqrt(max((ks - 1) / (kn2 * c2), 0.0)) - 1
    return max(min(z_k, z_s), 0.0) / math.sqrt(1 + alpha1**2)


@pytest.mark.parametrize("k, ks", [(5e4, 1e4), (2e5, 3e4), (1e6, 1e4), (1e5, 1e6)])
def test_thm2_radius_is_the_closed_form_one(k, ks):
    got = predicted_radius(clx.controllers.OFBGradient(k=k, ks=ks), **CONSTS)
    assert got == pytest.approx(closed_form_thm2(k, ks), rel=1e-7)
    assert got > 0


def test_too_small_gains_predict_nothing_and_larger_gains_predict_more():
    assert predicted_radius(clx.controllers.OFBGradient(k=80.0, ks=20.0), **CONSTS) == 0.0
    radii = [predicted_radius(clx.controllers.OFBComposite(k=k, ks=k / 2), **CONSTS) for k in (1e5, 1e6, 1e7)]
    assert np.all(np.diff(radii) > 0)


def test_thm1_conditions_do_not_depend_on_the_radius():
    assert predicted_radius(clx.controllers.FSFB(kn1=1.0, kn2=1.0), **CONSTS) == math.inf
    assert predicted_radius(clx.controllers.FSFB(kn1=1.0, kn2=0.0), **CONSTS) == 0.0
