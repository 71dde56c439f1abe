"""Jacobians and linear solves that follow a vector field's structural pattern
(``_jacobian_pattern``): the Jacobian from fewer tangents (structurally orthogonal columns share
one), and ``W = I - c J`` solved block by block in block lower-triangular order.

The plan is made once per trace from the pattern alone (numpy, static):

- **Colours.** Columns whose patterns share no row are summed into one tangent (Curtis, Powell and
  Reid's grouping, 1974, here by greedy colouring, densest columns first):
  ``J[i, j] = T[colour[j], i]`` wherever ``pattern[i, j]``.
- **Blocks.** The strongly connected components of the dependence graph (``i`` depends on ``j``
  where ``pattern[i, j]``), ordered by level (a component's level is one more than the highest
  level it depends on). In that order ``W`` is block lower-triangular, and the components of one
  level do not depend on each other: each level is solved with one small dense inverse per
  component of more than one state and a division for each single state, after subtracting what
  the earlier levels contribute.

For the closed loop of ``FSFB`` (21 states) that is 10 tangents instead of 21, one 9 x 9 inverse
(``q``, ``q'``, ``theta_hat``) and 12 divisions (the filters), instead of a 21 x 21 inverse.
"""

import dataclasses

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from scipy.sparse import csgraph, csr_matrix

from .. import _linalg as linalg
from .._types import Array, Float


def colour_columns(pattern: np.ndarray) -> np.ndarray:
    """A colour per column such that no two columns of one colour share a row of ``pattern``
    (greedy, densest columns first)."""
    colours = np.full(pattern.shape[1], -1)
    rows_of = []  # rows already taken by each colour
    for j in sorted(range(pattern.shape[1]), key=lambda j: -int(pattern[:, j].sum())):
        for c, taken in enumerate(rows_of):
            if not (taken & pattern[:, j]).any():
                colours[j] = c
                taken |= pattern[:, j]
                break
        else:
            colours[j] = len(rows_of)
            rows_of.append(pattern[:, j].copy())
    return colours


def _levels(pattern: np.ndarray):
    """Strongly connected components (labels) and the level of each."""
    m = pattern.shape[0]
    n_comp, label = csgraph.connected_components(csr_matrix(pattern.T), directed=True, connection="strong")
    depends = np.zeros((n_comp, n_comp), bool)  # depends[a, b]: component a reads component b
    rows, cols = np.nonzero(pattern)
    depends[label[rows], label[cols]] = True
    np.fill_diagonal(depends, False)
    level = np.zeros(n_comp, int)
    for _ in range(m):
        new = np.array([max((level[b] + 1 for b in np.nonzero(depends[a])[0]), default=0) for a in range(n_comp)])
        if np.array_equal(new, level):
            break
        level = new
    return label, level


@dataclasses.dataclass(frozen=True)
class Level:
    """One level of the permuted order: its components of more than one state (each a dense block),
    then its single states; positions are in the permuted order."""

    start: int
    blocks: tuple[tuple[int, int], ...]  # (start, stop) of each block
    singles: tuple[int, int]  # (start, stop) of the single states


@dataclasses.dataclass(frozen=True, eq=False)
class BlockPlan:
    """Static plan for the Jacobian and the solves with ``W`` of one vector field's pattern."""

    pattern: np.ndarray  # (m, m) bool, with the diagonal
    colours: np.ndarray  # (m,) int
    order: np.ndarray  # (m,) permuted position -> state index
    levels: tuple[Level, ...]

    @property
    def size(self) -> int:
        return len(self.order)

    @property
    def num_colours(self) -> int:
        return int(self.colours.max()) + 1 if self.size else 0

    @property
    def inverse_order(self) -> np.ndarray:
        return np.argsort(self.order)

    def seeds(self, dtype) -> Float[Array, "c m"]:
        """One tangent per colour, in the permuted order: the sum of its columns' unit vectors."""
        return jnp.asarray(np.eye(self.num_colours)[self.colours[self.order]].T, dtype)

    def jacobian(self, compressed: Float[Array, "c m"]) -> Float[Array, "m m"]:
        """``J`` in the permuted order from the colours' tangents ``compressed[c] = J seeds[c]``
        (both in the permuted order)."""
        m, p = self.size, self.order
        flat = (self.colours[p][None, :] * m + np.arange(m)[:, None]).reshape(-1)
        mask = self.pattern[np.ix_(p, p)]
        values = compressed.reshape(-1)[flat].reshape(m, m)
        return jnp.where(mask, values, 0.0)


def plan_from_pattern(pattern: np.ndarray) -> BlockPlan:
    """The plan of a square structural pattern (``pattern[i, j]``: ``f_i`` may depend on ``y_j``;
    the diagonal is added). A full pattern gives one dense block and one colour per column."""
    m = pattern.shape[0]
    pattern = np.asarray(pattern, bool) | np.eye(m, dtype=bool)
    label, level = _levels(pattern)
    sizes = np.bincount(label, minlength=len(level))
    order, levels = [], []
    for lv in range(int(level.max()) + 1 if m else 0):
        start = len(order)
        comps = [c for c in range(len(level)) if level[c] == lv]
        blocks = []
        for c in (c for c in comps if sizes[c] > 1):
            members = np.nonzero(label == c)[0]
            blocks.append((len(order), len(order) + len(members)))
            order.extend(members)
        singles_start = len(order)
        order.extend(sorted(int(np.nonzero(label == c)[0][0]) for c in comps if sizes[c] == 1))
        levels.append(Level(start=start, blocks=tuple(blocks), singles=(singles_start, len(order))))
    return BlockPlan(pattern=pattern, colours=colour_columns(pattern), order=np.array(order, int), levels=tuple(levels))


def take(x: Float[Array, " m"], index: np.ndarray) -> Float[Array, " k"]:
    """``x[index]`` for a static ``index``, as slices of its contiguous runs (cheaper than a gather
    under vmap on CPU)."""
    if len(index) == 0:
        return x[:0]
    breaks = np.nonzero(np.diff(index) != 1)[0] + 1
    runs = np.split(index, breaks)
    if len(runs) > max(1, len(index) // 2):
        return x[index]
    parts = [x[r[0]:r[-1] + 1] for r in runs]
    return parts[0] if len(parts) == 1 else jnp.concatenate(parts)


class Factors(eqx.Module):
    """``W = I - c J`` factored along a plan: each block's inverse, each single's reciprocal, and
    ``c J`` (read below the levels' diagonal blocks)."""

    plan: BlockPlan = eqx.field(static=True)
    cJ: Float[Array, "m m"]
    block_inverses: tuple  # per level, one inverse per block
    single_reciprocals: tuple  # per level, 1 / (1 - c J_ii) of its single states (None if none)

    def solve(self, bp: Float[Array, " m"]) -> Float[Array, " m"]:
        """``W^-1 b``, ``b`` and the result in the plan's permuted order (``take(b, plan.order)``)."""
        plan = self.plan
        pieces = []
        for level, inverses, reciprocal in zip(plan.levels, self.block_inverses, self.single_reciprocals):
            stop = level.singles[1]
            r = bp[level.start:stop]
            if level.start > 0:
                r = r + self.cJ[level.start:stop, :level.start] @ jnp.concatenate(pieces)
            out = [inv @ r[s - level.start:e - level.start] for (s, e), inv in zip(level.blocks, inverses)]
            if reciprocal is not None:
                out.append(reciprocal * r[level.singles[0] - level.start:])
            pieces.append(out[0] if len(out) == 1 else jnp.concatenate(out))
        return pieces[0] if len(pieces) == 1 else jnp.concatenate(pieces)


def factor(plan: BlockPlan, J: Float[Array, "m m"], c) -> Factors:
    """Factor ``W = I - c J`` (``J`` in the plan's permuted order, as ``BlockPlan.jacobian`` gives it)."""
    cJ = c * J
    inverses, reciprocals = [], []
    for level in plan.levels:
        inverses.append(tuple(linalg.inv_unpivoted(jnp.eye(e - s, dtype=J.dtype) - cJ[s:e, s:e])
                              for s, e in level.blocks))
        s, e = level.singles
        reciprocals.append(None if e == s else 1.0 / (1.0 - jnp.diagonal(cJ)[s:e]))
    return Factors(plan=plan, cJ=cJ, block_inverses=tuple(inverses), single_reciprocals=tuple(reciprocals))
