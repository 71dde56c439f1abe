"""The plants a config can sample, checked before the run: ``clx.systems.check`` on the nominal
system (built-in or user), then ``M(q; theta)`` positive definite at every corner of the sampled
``theta`` range.

Why corners suffice: ``M`` is linear in ``theta``, so its smallest eigenvalue (a minimum of linear
functions of ``theta``) is concave in ``theta``, and its minimum over a box is at a vertex. The
box of each form: ``uniform``/``log_uniform`` [low, high]; ``relative_uniform`` nominal (1 +- r);
``normal`` mean +- 4 std and ``relative_normal`` nominal (1 +- 4 s) (a draw leaves this box with
probability about 6e-5 per entry); ``choice``/``grid`` each value; fixed and ``nominal`` the value.
The eigenvalues are those of ``clx.systems.inertia_bounds`` (the joint range's configurations).
"""

from __future__ import annotations

import itertools

import numpy as np

from ..systems._lagrangian_system import LagrangianSystem
from ..systems._check import check
from ..systems._system import inertia_bounds
from ._sampled import Sampled

NORMAL_SIGMAS = 4.0
MAX_VERTICES = 4096


def theta_box(s: Sampled, nominal: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """The boxes ``(low, high)`` (per entry) that hold the values ``s`` can draw."""
    p = nominal.shape
    if s.kind == "nominal":
        return [(nominal, nominal)]
    if s.kind == "fixed":
        v = np.broadcast_to(s.params[0], p)
        return [(v, v)]
    if s.kind in ("uniform", "log_uniform"):
        return [(np.broadcast_to(s.params[0], p), np.broadcast_to(s.params[1], p))]
    if s.kind == "normal":
        mean, std = np.broadcast_to(s.params[0], p), np.broadcast_to(s.params[1], p)
        return [(mean - NORMAL_SIGMAS * std, mean + NORMAL_SIGMAS * std)]
    if s.kind in ("relative_uniform", "relative_normal"):
        r = np.broadcast_to(s.params[0], p) * (NORMAL_SIGMAS if s.kind == "relative_normal" else 1.0)
        a, b = nominal * (1 - r), nominal * (1 + r)
        return [(np.minimum(a, b), np.maximum(a, b))]
    return [(np.broadcast_to(v, p), np.broadcast_to(v, p)) for v in s.params]  # choice, grid


def box_vertices(low: np.ndarray, high: np.ndarray, seed: int = 0) -> np.ndarray:
    """The vertices of the box (only the entries with low < high vary); above ``MAX_VERTICES``,
    that many random vertices plus the two extreme ones."""
    free = np.flatnonzero(low < high)
    if 2 ** len(free) <= MAX_VERTICES:
        picks = np.array(list(itertools.product((False, True), repeat=len(free))), bool).reshape(2 ** len(free),
                                                                                                len(free))
    else:
        rng = np.random.default_rng(seed)
        picks = np.concatenate([np.zeros((1, len(free)), bool), np.ones((1, len(free)), bool),
                                rng.random((MAX_VERTICES, len(free))) < 0.5])
    out = np.tile(low, (len(picks), 1))
    out[:, free] = np.where(picks, high[free], low[free])
    return out


def _fmt(x) -> str:
    return np.array2string(np.asarray(x), precision=4, separator=", ", max_line_width=10_000)


def check_plants(system, theta: Sampled) -> list[tuple[str, str]]:
    """Problems ``(path, message)`` of the plants: the nominal system's properties, then ``M``
    positive definite over the sampled ``theta`` range (see the module docstring)."""
    if not isinstance(system, LagrangianSystem):  # a LagrangianSystem was checked when built
        try:
            check(system)
        except ValueError as err:
            return [("system", str(err).splitlines()[0])]
    nominal = np.asarray(system.theta, float)
    m1, m2 = inertia_bounds(system)
    if not m1 > 1e-12 * max(abs(m2), 1e-300):
        return [("system.theta", f"M(q) is not positive definite at theta = {_fmt(nominal)}: its smallest "
                                 f"eigenvalue over the joint range is {m1:.4g}; a physical plant needs M > 0")]
    for low, high in theta_box(theta, nominal):
        vertices = box_vertices(np.asarray(low, float), np.asarray(high, float))
        lo, hi = inertia_bounds(system, thetas=vertices)
        bad = np.flatnonzero(~(lo > 1e-12 * np.maximum(np.abs(hi), 1e-300)))
        if bad.size:
            k = int(bad[0])
            return [("sampling.theta", f"can draw plants whose M(q) is not positive definite: at theta = "
                                       f"{_fmt(vertices[k])}, a corner of the sampled range, its smallest eigenvalue "
                                       f"is {lo[k]:.4g}; narrow the range (a normal is checked over +-4 sigma)")]
    return []
