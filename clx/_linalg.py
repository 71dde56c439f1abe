"""Dense linear algebra of the small matrices in a run (``p x p`` parameter blocks, ``n x n`` or
``2n + n`` arm blocks) in plain ``jnp`` operations: no LAPACK custom calls in a run's program.

Why: on XLA:CPU jaxlib 0.10's batched LAPACK kernels (``potrf``, ``syevd``, ``getrf``, ...)
split a large batch over the intra-op thread pool with ``ParallelBatchMap`` and wait for it on a
pool thread. When two such calls run at once and the pool has no free thread, both wait forever:
seen as chunks of 1024-8192 runs that never finish (every thread parked, two ``lapack_dsyevd_ffi``
frames in ``BlockingCounter::Wait``), with ``--xla_cpu_multi_thread_eigen=false`` and
``OPENBLAS_NUM_THREADS=1`` alike. jaxlib 0.11 runs those kernels inline; 0.10.2 is the newest on
the registry here. Measured cost against LAPACK (benchmarks/notes.md, third round): a KenCarp5
run +3 %, the default config's experiment program 15.9 -> ~20 s to compile.
"""

import jax
import jax.numpy as jnp
import numpy as np

from ._types import Array, Float

JACOBI_SWEEPS = 8  # cyclic Jacobi converges quadratically: 5x5 reaches ~1e-16 in 5, 12x12 in 7


def _cholesky_entries(A) -> list[list]:
    """The lower Cholesky factor's entries as a nested list (zeros above the diagonal)."""
    m = A.shape[-1]
    zero = jnp.zeros((), A.dtype)
    L = [[zero] * m for _ in range(m)]
    for j in range(m):
        L[j][j] = jnp.sqrt(A[j, j] - sum((L[j][k] * L[j][k] for k in range(j)), zero))
        for i in range(j + 1, m):
            L[i][j] = (A[i, j] - sum((L[i][k] * L[j][k] for k in range(j)), zero)) / L[j][j]
    return L


def cholesky(A: Float[Array, "m m"]) -> Float[Array, "m m"]:
    """Lower Cholesky factor of a symmetric positive-definite ``A`` (unrolled; NaN where ``A`` is not
    positive definite, as ``jnp.linalg.cholesky``)."""
    return jnp.stack([jnp.stack(row) for row in _cholesky_entries(A)])


def spd_solve(A: Float[Array, "m m"], b: Float[Array, " m"]) -> Float[Array, " m"]:
    """Solve ``A x = b`` for a small symmetric positive-definite ``A`` (the arm's ``M(q)``) by the
    unrolled Cholesky factorisation and two substitutions. Under vmap on CPU this is several times
    faster than LAPACK's per-matrix calls (and, measured, than Cramer's rule for 2x2); past 8 x 8,
    ``solve``."""
    m = A.shape[-1]
    if m > 8:
        return solve(A, b)
    L = _cholesky_entries(A)
    y = [None] * m
    for i in range(m):
        y[i] = (b[i] - sum(L[i][k] * y[k] for k in range(i))) / L[i][i]
    x = [None] * m
    for i in reversed(range(m)):
        x[i] = (y[i] - sum(L[k][i] * x[k] for k in range(i + 1, m))) / L[i][i]
    return jnp.stack(x)


def lower_triangular_inverse(L: Float[Array, "m m"]) -> Float[Array, "m m"]:
    """``L^-1`` for a lower-triangular ``L`` with a non-zero diagonal (forward substitution)."""
    m = L.shape[-1]
    X = [[jnp.zeros((), L.dtype)] * m for _ in range(m)]
    for j in range(m):
        X[j][j] = 1.0 / L[j, j]
        for i in range(j + 1, m):
            s = sum((L[i, k] * X[k][j] for k in range(j, i)), jnp.zeros((), L.dtype))
            X[i][j] = -s / L[i, i]
    return jnp.stack([jnp.stack(row) for row in X])


def _rotation(app, aqq, apq):
    """``(t, c, s)`` of the Jacobi rotation that zeroes ``apq`` (Golub and Van Loan, 8.5.2)."""
    tau = (aqq - app) / jnp.where(apq == 0, 1.0, 2.0 * apq)
    t = jnp.where(tau >= 0, 1.0, -1.0) / (jnp.abs(tau) + jnp.sqrt(1.0 + tau * tau))
    t = jnp.where(jnp.abs(apq) <= jnp.finfo(apq.dtype).tiny, 0.0, t)
    c = 1.0 / jnp.sqrt(1.0 + t * t)
    return t, c, t * c


def _jacobi_sweep(A, V):
    """One cyclic sweep of Jacobi rotations over every pair ``(a, b)``, ``a < b``, on the entries as
    nested lists of scalars (elementwise operations only: no scatter, quick to compile)."""
    m = A.shape[-1]
    a_ = [[A[i, j] for j in range(m)] for i in range(m)]
    v_ = [[V[i, j] for j in range(m)] for i in range(m)]
    for a in range(m - 1):
        for b in range(a + 1, m):
            apq = a_[a][b]
            t, c, s = _rotation(a_[a][a], a_[b][b], apq)
            # A <- J^T A J and V <- V J, J the rotation in the (a, b) plane
            a_[a][a], a_[b][b] = a_[a][a] - t * apq, a_[b][b] + t * apq
            a_[a][b] = a_[b][a] = jnp.zeros_like(apq)
            for r in range(m):
                if r != a and r != b:
                    ra, rb = a_[r][a], a_[r][b]
                    a_[r][a] = a_[a][r] = c * ra - s * rb
                    a_[r][b] = a_[b][r] = s * ra + c * rb
                va, vb = v_[r][a], v_[r][b]
                v_[r][a], v_[r][b] = c * va - s * vb, s * va + c * vb
    return jnp.stack([jnp.stack(row) for row in a_]), jnp.stack([jnp.stack(row) for row in v_])


def _jacobi_rotation(A, V, a, b):
    """One Jacobi rotation in the ``(a, b)`` plane with traced indices (dynamic rows and columns:
    a compile cost independent of the size, for the larger matrices)."""
    _, c, s = _rotation(A[a, a], A[b, b], A[a, b])
    row_a, row_b = A[a], A[b]
    A = A.at[a].set(c * row_a - s * row_b).at[b].set(s * row_a + c * row_b)
    col_a, col_b = A[:, a], A[:, b]
    A = A.at[:, a].set(c * col_a - s * col_b).at[:, b].set(s * col_a + c * col_b)
    col_a, col_b = V[:, a], V[:, b]
    V = V.at[:, a].set(c * col_a - s * col_b).at[:, b].set(s * col_a + c * col_b)
    return A, V


UNROLLED_MAX = 6  # up to 6 x 6 a sweep can be unrolled (fastest to run); beyond, its compile time grows as m^3


def eigh(A: Float[Array, "m m"], sweeps: int = JACOBI_SWEEPS, unrolled: bool | None = None
         ) -> tuple[Float[Array, " m"], Float[Array, "m m"]]:
    """Eigenvalues (ascending) and orthonormal eigenvectors (columns) of a symmetric ``A`` by the
    cyclic Jacobi method, ``sweeps`` sweeps (a fixed count: under ``vmap`` a loop runs to its
    longest member anyway). ``unrolled``: each sweep as straight-line code (the default up to
    ``UNROLLED_MAX``; for the solver's per-segment call) or one rotation per loop iteration with
    dynamic indices (a compile time independent of the size; for once-per-run uses)."""
    m = A.shape[-1]
    A = 0.5 * (A + A.T)
    V = jnp.eye(m, dtype=A.dtype)
    unrolled = m <= UNROLLED_MAX if unrolled is None else unrolled
    if m > 1 and unrolled:
        A, V = jax.lax.fori_loop(0, sweeps, lambda _, av: _jacobi_sweep(*av), (A, V))
    elif m > 1:
        pairs = np.array([(a, b) for a in range(m - 1) for b in range(a + 1, m)])
        first, second = jnp.asarray(pairs[:, 0]), jnp.asarray(pairs[:, 1])

        def rotate(k, av):
            k = k % len(pairs)
            return _jacobi_rotation(*av, first[k], second[k])

        A, V = jax.lax.fori_loop(0, sweeps * len(pairs), rotate, (A, V))
    w = jnp.diagonal(A)
    order = jnp.argsort(w)
    return w[order], V[:, order]


def eigvalsh(A: Float[Array, "m m"]) -> Float[Array, " m"]:
    """Eigenvalues (ascending) of a symmetric ``A`` (``eigh``'s, in its quick-to-compile form: the
    metrics and checks call it once per run)."""
    return eigh(A, unrolled=False)[0]


def solve(A: Float[Array, "m m"], B: Array) -> Array:
    """``A^-1 B`` (``B``: a vector or a matrix of columns) by Gaussian elimination with partial
    pivoting, unrolled over the columns."""
    m = A.shape[-1]
    vector = B.ndim == 1
    M = jnp.concatenate([A, B[:, None] if vector else B], axis=1)
    rows = jnp.arange(m)
    for k in range(m):
        pivot = jnp.argmax(jnp.where(rows >= k, jnp.abs(M[:, k]), -1.0))
        row_k, row_p = M[k], M[pivot]
        M = M.at[pivot].set(row_k).at[k].set(row_p)
        factors = jnp.where(rows > k, M[:, k] / M[k, k], 0.0)
        M = M - factors[:, None] * M[k][None, :]
    X = [None] * m
    for i in reversed(range(m)):
        s = M[i, m:] - sum((M[i, j] * X[j] for j in range(i + 1, m)), jnp.zeros_like(M[i, m:]))
        X[i] = s / M[i, i]
    X = jnp.stack(X)
    return X[:, 0] if vector else X


def inv(A: Float[Array, "m m"]) -> Float[Array, "m m"]:
    """``A^-1`` (``solve`` against the identity)."""
    return solve(A, jnp.eye(A.shape[-1], dtype=A.dtype))


PIVOT_TOLERANCE = 1e-12  # relative to max |A_ij|: below it a pivot reads as zero


def inv_unpivoted(A: Float[Array, "m m"]) -> Float[Array, "m m"]:
    """``A^-1`` by in-place Gauss-Jordan elimination without pivoting, for ``W = I - h gamma J``
    (near the identity at small steps). A pivot below ``PIVOT_TOLERANCE max |A_ij|`` gives a
    non-finite result (which a step-size controller rejects), not a finite, inaccurate inverse.
    Measured under vmap at 21 x 21: 2.3x faster than ``inv``, whose pivot search and row exchange
    are a gather and a scatter per column (11 against 26 us a matrix)."""
    m = A.shape[-1]
    rows = jnp.arange(m)
    threshold = PIVOT_TOLERANCE * jnp.max(jnp.abs(A))
    M = A
    for k in range(m):
        pivot = M[k, k]
        usable = jnp.abs(pivot) > threshold
        p_inv = jnp.where(usable, 1.0 / jnp.where(usable, pivot, 1.0), jnp.nan)
        col = M[:, k]
        row = M[k] * p_inv
        M = M - jnp.outer(col, row)
        M = M.at[k].set(row).at[:, k].set(jnp.where(rows == k, p_inv, -col * p_inv))
    return M
