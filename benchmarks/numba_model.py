"""The strong scipy peers: the same closed loop as ``scipy_model`` with a numba-compiled RHS,
under ``scipy.integrate.solve_ivp`` (LSODA, RK45) and, when it installs, ``numbalsoda`` (LSODA
called from compiled code with a ``cfunc`` RHS, no Python per step). One run at a time per
process; ``peer_throughput`` runs one process per core (``multiprocessing``).

State vector (21) as in ``scipy_model``. The CL term's ``A = sum Y_i^T Y_i``, ``b = sum Y_i^T U_i``
and the plant's theta are passed as one parameter vector ``p = (theta (5), A (25), b (5))``.
"""

from __future__ import annotations

import math
import os
import time

import numpy as np

try:
    import numba
except ImportError:  # pragma: no cover - the benchmark reports the peer as not installed
    numba = None

try:
    import numbalsoda
except ImportError:  # pragma: no cover
    numbalsoda = None

ALPHA, KP, KR, GAMMA, K_THETA, BETA = 2.0, 20.0, 20.0, 5.0, 1.0, 5.0


def _rhs_body(t, y, dy, p):
    a0, a1, w, c = 0.7, 1.2, 1.0, 0.3
    s, co = math.sin(w * t), math.cos(w * t)
    E = math.exp(-c * t**3)
    g, dg, ddg = 1.0 - E, 3 * c * t**2 * E, (6 * c * t - 9 * c**2 * t**4) * E
    qd0, qd1 = a0 * s * g, a1 * s * g
    dqd0, dqd1 = a0 * (w * co * g + s * dg), a1 * (w * co * g + s * dg)
    dd = -w * w * s * g + 2 * w * co * dg + s * ddg
    ddqd0, ddqd1 = a0 * dd, a1 * dd
    # desired regressor Y_d (2 x 5)
    c2d, s2d = math.cos(qd1), math.sin(qd1)
    Y00, Y01 = ddqd0, ddqd1
    Y02 = c2d * (2 * ddqd0 + ddqd1) - s2d * (dqd1 * dqd0 + (dqd0 + dqd1) * dqd1)
    Y03, Y04 = dqd0, 0.0
    Y10, Y11, Y12, Y13, Y14 = 0.0, ddqd0 + ddqd1, c2d * ddqd0 + s2d * dqd0 * dqd0, 0.0, dqd1
    q0, q1, v0, v1 = y[0], y[1], y[2], y[3]
    e0, e1 = qd0 - q0, qd1 - q1
    r0, r1 = dqd0 - v0 + ALPHA * e0, dqd1 - v1 + ALPHA * e1
    th = y[16:21]
    tau0 = Y00 * th[0] + Y01 * th[1] + Y02 * th[2] + Y03 * th[3] + Y04 * th[4] + KP * e0 + KR * r0
    tau1 = Y10 * th[0] + Y11 * th[1] + Y12 * th[2] + Y13 * th[3] + Y14 * th[4] + KP * e1 + KR * r1
    # plant
    p1, p2, p3, fd1, fd2 = p[0], p[1], p[2], p[3], p[4]
    c2, s2 = math.cos(q1), math.sin(q1)
    m00, m01, m11 = p1 + 2 * p3 * c2, p2 + p3 * c2, p2
    h0 = tau0 + p3 * s2 * v1 * v0 + p3 * s2 * (v0 + v1) * v1 - fd1 * v0
    h1 = tau1 - p3 * s2 * v0 * v0 - fd2 * v1
    det = m00 * m11 - m01 * m01
    dy[0], dy[1] = v0, v1
    dy[2] = (m11 * h0 - m01 * h1) / det
    dy[3] = (-m01 * h0 + m00 * h1) / det
    dy[4], dy[5] = BETA * (tau0 - y[4]), BETA * (tau1 - y[5])
    Yd = (Y00, Y01, Y02, Y03, Y04, Y10, Y11, Y12, Y13, Y14)
    for k in range(10):
        dy[6 + k] = BETA * (Yd[k] - y[6 + k])
    Ytr = (Y00 * r0 + Y10 * r1, Y01 * r0 + Y11 * r1, Y02 * r0 + Y12 * r1, Y03 * r0 + Y13 * r1, Y04 * r0 + Y14 * r1)
    for i in range(5):
        cl = p[30 + i]
        for j in range(5):
            cl -= p[5 + 5 * i + j] * th[j]
        dy[16 + i] = GAMMA * (Ytr[i] + K_THETA * cl)


if numba is not None:
    _rhs_compiled = numba.njit(cache=True)(_rhs_body)

    @numba.njit(cache=True)
    def rhs_array(t, y, p):
        dy = np.empty(21)
        _rhs_compiled(t, y, dy, p)
        return dy

    if numbalsoda is not None:

        @numba.cfunc(numbalsoda.lsoda_sig)
        def _rhs_cfunc(t, u, du, p):
            _rhs_compiled(t, numba.carray(u, (21,)), numba.carray(du, (21,)), numba.carray(p, (35,)))

        LSODA_ADDRESS = _rhs_cfunc.address


def run(q0, theta, *, method="LSODA", t1=20.0, stack_times=np.linspace(0.5, 5.0, 20), rtol=1e-6, atol=1e-8):
    """One run with the compiled RHS: final state (21,) and steps (numbalsoda: None, not reported)."""
    from scipy.integrate import solve_ivp

    y = np.zeros(21)
    y[0:2] = q0
    p = np.zeros(35)
    p[0:5] = theta
    bounds = [0.0, *[float(t) for t in stack_times if t < t1], float(t1)]
    steps = 0
    for k in range(len(bounds) - 1):
        if method == "numbalsoda":
            ys, ok = numbalsoda.lsoda(LSODA_ADDRESS, y, np.array([bounds[k], bounds[k + 1]]), data=p, rtol=rtol, atol=atol)
            if not ok:
                raise RuntimeError(f"numbalsoda failed on segment {k}")
            y = ys[-1].copy()
            steps = None
        else:
            sol = solve_ivp(rhs_array, (bounds[k], bounds[k + 1]), y, method=method, rtol=rtol, atol=atol, args=(p,))
            if sol.status != 0:
                raise RuntimeError(f"solve_ivp failed on segment {k}: {sol.message}")
            y = sol.y[:, -1].copy()
            steps += len(sol.t) - 1
        if k < len(bounds) - 2:
            Y_i, U_i = y[6:16].reshape(2, 5), y[4:6]
            A = p[5:30].reshape(5, 5) + Y_i.T @ Y_i
            p[5:30] = A.ravel()
            p[30:35] += Y_i.T @ U_i
    return y, steps


def _worker(task):
    q0s, thetas, method, kw = task
    run(q0s[0], thetas[0], method=method, **kw)  # warm (numba cache, imports) before timing
    t0 = time.perf_counter()
    out = [run(q, th, method=method, **kw) for q, th in zip(q0s, thetas)]
    return time.perf_counter() - t0, out


def peer_throughput(q0s, thetas, method, processes=None, **kw) -> dict:
    """Runs per second with one process per core, each taking an equal share of the runs."""
    import multiprocessing as mp

    processes = processes or os.cpu_count() or 1
    shares = np.array_split(np.arange(len(q0s)), processes)
    tasks = [(q0s[s], thetas[s], method, kw) for s in shares if len(s)]
    ctx = mp.get_context("spawn")
    t0 = time.perf_counter()
    with ctx.Pool(len(tasks)) as pool:
        results = pool.map(_worker, tasks)
    total = time.perf_counter() - t0
    busiest = max(r[0] for r in results)
    outs = [o for r in results for o in r[1]]
    steps = [s for _, s in outs if s is not None]
    return dict(
        method=method, processes=len(tasks), n_runs=len(q0s), runs_per_s=len(q0s) / busiest,
        per_run_s_one_core=float(np.mean([r[0] / len(t[0]) for r, t in zip(results, tasks)])),
        wall_with_startup_s=total, steps_mean=float(np.mean(steps)) if steps else None,
        finals=np.stack([np.concatenate([y[0:4], y[16:21]]) for y, _ in outs]),
    )
