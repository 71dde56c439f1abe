"""Shell sampling: initial conditions on spheres of a given radius in the theorem's error coordinates.

``sampling.shell: {e0: R, theta_tilde0: S}`` places every run's initial tracking error on the
sphere ``|e(0)| = R`` and (when ``theta_tilde0`` is given) its initial parameter error on the
sphere ``|theta_tilde(0)| = S``, each in a direction drawn uniformly on the unit sphere:

    q(0)          = q_d(0) - R u,        u ~ uniform on S^(n-1)   (e = q_d - q)
    theta_hat(0)  = theta - S v,         v ~ uniform on S^(p-1)   (theta: the run's own plant)

``R`` and ``S`` are sampled scalars like any input (a number, a distribution or a grid axis, never
negative), so a grid of radii sweeps shells, and a radius search (``clx.experiments.radius_search``)
sets ``R`` per probe. A direction is ``g / |g|`` with ``g`` standard normal (Muller 1959), drawn
from the sample's key folded with the direction's name (``SHELL_DIRECTIONS``): it depends on
``(seed, repetition)`` only, the same at every radius (common random numbers along a search).

The velocity coordinate of the theorem's error (``r(0) = e'(0) + alpha e(0)`` for Theorem 1,
``eta(0)`` for Theorems 2-3) follows from ``e(0)`` and ``e'(0) = q_d'(0) - q'(0)``; with Assumption 1
(``q'(0) = 0``) ``e'(0) = q_d'(0)``, which is zero for the built-in trajectories.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from ._sampled import Sampled

SHELL_ENTRIES = ("e0", "theta_tilde0")  # sampling.shell's radii
SHELL_DIRECTIONS = {"e0": "shell.e0_direction", "theta_tilde0": "shell.theta_tilde0_direction"}


def unit_direction(key, dim: int):
    """A direction uniform on the unit sphere of ``R^dim`` (traceable): a normal draw over its norm."""
    g = jax.random.normal(key, (dim,), jnp.float64)
    return g / jnp.linalg.norm(g)


def shell_entries(shell) -> dict[str, Sampled]:
    """The radii a ``sampling.shell`` section samples, by name (empty without the section)."""
    if shell is None:
        return {}
    return {name: getattr(shell, name) for name in SHELL_ENTRIES if getattr(shell, name) is not None}


def place_on_shells(out: dict, directions: dict, qd0: np.ndarray) -> dict:
    """``out`` (a batch's inputs, host arrays) with ``q0`` and ``theta_hat0`` moved onto the shells of
    radii ``out["shell.e0"]`` / ``out["shell.theta_tilde0"]`` along the unit ``directions`` (one row
    per sample; ``qd0``: each sample's ``q_d(0)``)."""
    out = dict(out)
    if "shell.e0" in out:
        out["q0"] = np.ascontiguousarray(qd0 - out["shell.e0"][:, None] * directions["e0"])
    if "shell.theta_tilde0" in out:
        out["theta_hat0"] = np.ascontiguousarray(out["theta"] - out["shell.theta_tilde0"][:, None]
                                                 * directions["theta_tilde0"])
    return out
