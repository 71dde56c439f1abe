"""clx.simulate against an independent implementation of the three laws: a numpy right-hand side
written from SPEC.md (sections 1-4), integrated by scipy's solve_ivp in segments between the
stack's instants, recording U_i = tau_f(t_i) and Y_i = Y_df(t_i) from its own state. Nothing here
calls clx except to build the run being checked."""

import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_ivp

import clx

THETA = np.array([3.473, 0.196, 0.242, 5.3, 1.1])  # SPEC 1: (p1, p2, p3, fd1, fd2)
AMPLITUDE, RAMP = np.array([0.7, 1.2]), 0.3  # SPEC 2: q_d = a sin(t) (1 - exp(-0.3 t^3))
STACK_TIMES = np.array([0.4, 0.9, 1.3, 1.8])
T1, TS = 2.5, np.linspace(0.0, 2.5, 11)
Q0, THETA_HAT0 = np.array([0.3, -0.2]), np.array([2.5, 0.3, 0.1, 4.0, 0.6])

FSFB = dict(alpha=2.0, kp=15.0, kr=12.0, gamma=4.0, k_theta=0.7, beta=6.0, kn1=0.05, kn2=1e-3, rho1=(1.0, 0.5),
            rho2=(1.0, 1.0))
OFB = dict(k=4.0, ks=18.0, alpha1=2.0, alpha2=1.5, alpha3=1.0, k_theta=0.8, beta=6.0)
GRADIENT = dict(OFB, gamma=4.0)
COMPOSITE = dict(OFB, P0=3.0)


# --- SPEC 1 and 2, by hand ------------------------------------------------------------------------
def inertia(q):
    p1, p2, p3 = THETA[:3]
    c2 = np.cos(q[1])
    return np.array([[p1 + 2 * p3 * c2, p2 + p3 * c2], [p2 + p3 * c2, p2]])


def coriolis(q, dq):
    p3, s2 = THETA[2], np.sin(q[1])
    return np.array([[-p3 * s2 * dq[1], -p3 * s2 * (dq[0] + dq[1])], [p3 * s2 * dq[0], 0.0]])


def regressor(q, dq, ddq):
    """Y with Y theta = M ddq + C dq + F_d dq, read off the SPEC's M and C."""
    c2, s2 = np.cos(q[1]), np.sin(q[1])
    zero = 0.0 * c2
    return np.array([
        [ddq[0], ddq[1], c2 * (2 * ddq[0] + ddq[1]) - s2 * (dq[0] * dq[1] + (dq[0] + dq[1]) * dq[1]), dq[0], zero],
        [zero, ddq[0] + ddq[1], c2 * ddq[0] + s2 * dq[0] ** 2, zero, dq[1]],
    ])


def desired(t):
    """q_d and its first three derivatives (Leibniz on sin(t) g(t), g = 1 - exp(-c t^3))."""
    c, E = RAMP, np.exp(-RAMP * t**3)
    g = (1 - E, 3 * c * t**2 * E, (6 * c * t - 9 * c**2 * t**4) * E, (6 * c - 54 * c**2 * t**3 + 27 * c**3 * t**6) * E)
    s, co = np.sin(t), np.cos(t)
    return (AMPLITUDE * s * g[0], AMPLITUDE * (co * g[0] + s * g[1]), AMPLITUDE * (-s * g[0] + 2 * co * g[1] + s * g[2]),
            AMPLITUDE * (-co * g[0] - 3 * s * g[1] + 3 * co * g[2] + s * g[3]))


def desired_regressor(t):
    qd, dqd, ddqd, _ = desired(t)
    return regressor(qd, dqd, ddqd)


def complex_step(f, t, h=1e-30):
    """f'(t) to machine precision for an analytic f written in plain arithmetic."""
    return np.imag(f(t + 1j * h)) / h


def desired_regressor_rate(t):
    return complex_step(desired_regressor, t)


def test_hand_derivatives_are_consistent():
    for t in (0.0, 0.37, 1.9, 4.2):
        d = desired(t)
        for k in range(3):
            np.testing.assert_allclose(complex_step(lambda s: desired(s)[k], t), d[k + 1], rtol=1e-13, atol=1e-14)
    q, dq, ddq = np.array([0.4, -1.1]), np.array([0.7, 0.2]), np.array([-0.3, 1.4])
    np.testing.assert_allclose(regressor(q, dq, ddq) @ THETA,
                               inertia(q) @ ddq + coriolis(q, dq) @ dq + THETA[3:] * dq, rtol=1e-14)


def filtered_desired_regressor(beta, times):
    """Y_df(t_i) from Y_df' = beta (Y_d - Y_df), Y_df(0) = 0."""
    sol = solve_ivp(lambda t, y: beta * (desired_regressor(t).ravel() - y), (0.0, times[-1]), np.zeros(10),
                    method="DOP853", t_eval=times, rtol=1e-12, atol=1e-14)
    return sol.y.T.reshape(-1, 2, 5)


# --- SPEC 3 and 4: the closed loop --------------------------------------------------------------
class Loop:
    """State vector (q, dq, tau_f, Y_df, law...) and the law's right-hand side; the stack
    (recorded Y_i, U_i, rho_i) is set by ``run`` between segments."""

    def __init__(self, law, gains):
        self.law, self.g = law, gains
        self.Y, self.U, self.rho = [], [], []
        # lambda_d = max_i |Y_i| over the stack, known before the run (Y_df depends on q_d alone)
        self.lambda_d = max(np.linalg.norm(Yi, 2) for Yi in filtered_desired_regressor(gains["beta"], STACK_TIMES))

    def cl(self, th):
        return sum((Yi.T @ (Ui - Yi @ th) for Yi, Ui in zip(self.Y, self.U)), np.zeros(5))

    def split(self, y):
        q, dq, tau_f, Ydf = y[0:2], y[2:4], y[4:6], y[6:16].reshape(2, 5)
        return q, dq, tau_f, Ydf, y[16:]

    def theta_hat(self, t, y):
        q, _, _, _, own = self.split(y)
        e = desired(t)[0] - q
        if self.law == "fsfb":
            return own
        if self.law == "gradient":
            return self.g["gamma"] * desired_regressor(t).T @ e + own[2:7]
        P = own[7:].reshape(5, 5)
        return P @ desired_regressor(t).T @ e + own[2:7]

    def rhs(self, t, y):
        g = self.g
        q, dq, tau_f, Ydf, own = self.split(y)
        qd, dqd, _, _ = desired(t)
        Yd = desired_regressor(t)
        e = qd - q
        if self.law == "fsfb":
            th = own
            r = dqd - dq + g["alpha"] * e
            x = np.sqrt(e @ e + r @ r)
            rho2 = g["rho2"][0] + g["rho2"][1] * x
            rho_bar = max(self.rho, default=0.0)
            vr = (g["kn1"] * rho2**2 + g["kn2"] * (g["k_theta"] * len(STACK_TIMES) * self.lambda_d * rho_bar) ** 2) * r
            tau = Yd @ th + g["kp"] * e + g["kr"] * r + vr
            d_own = g["gamma"] * (Yd.T @ r + g["k_theta"] * self.cl(th))
        else:
            w = own[0:2]
            e_f = w - g["k"] * e
            dw = -(g["alpha3"] + g["k"] * g["alpha2"]) * (w - g["k"] * e) - (g["k"] * g["alpha1"] - g["alpha2"]) * e
            dYd = desired_regressor_rate(t)
            th = self.theta_hat(t, y)
            tau = Yd @ th - g["k"] * g["ks"] * e_f + g["ks"] * e
            if self.law == "gradient":
                dpsi = g["gamma"] * (Yd.T @ (g["alpha1"] * e + g["alpha2"] * e_f) - dYd.T @ e + g["k_theta"] * self.cl(th))
                d_own = np.concatenate([dw, dpsi])
            else:
                P = own[7:].reshape(5, 5)
                eps = tau_f - Ydf @ th
                dpsi = (P @ Ydf.T @ eps + P @ Yd.T @ (g["alpha1"] * e + g["alpha2"] * e_f)
                        + P @ Ydf.T @ Ydf @ P @ Yd.T @ e - P @ dYd.T @ e + g["k_theta"] * P @ self.cl(th))
                dP = -P @ Ydf.T @ Ydf @ P
                d_own = np.concatenate([dw, dpsi, dP.ravel()])
        ddq = np.linalg.solve(inertia(q), tau - coriolis(q, dq) @ dq - THETA[3:] * dq)
        beta = g["beta"]
        return np.concatenate([dq, ddq, beta * (tau - tau_f), (beta * (Yd - Ydf)).ravel(), d_own]), tau

    def initial_state(self):
        e0 = desired(0.0)[0] - Q0
        Yd0 = desired_regressor(0.0)
        if self.law == "fsfb":
            own = THETA_HAT0
        elif self.law == "gradient":
            own = np.concatenate([self.g["k"] * e0, THETA_HAT0 - self.g["gamma"] * Yd0.T @ e0])
        else:
            P0 = self.g["P0"] * np.eye(5)
            own = np.concatenate([self.g["k"] * e0, THETA_HAT0 - P0 @ Yd0.T @ e0, P0.ravel()])
        return np.concatenate([Q0, np.zeros(2), np.zeros(2), np.zeros(10), own])

    def run(self):
        """Integrate segment by segment; at each t_i record U_i = tau_f(t_i), Y_i = Y_df(t_i) and
        (FSFB) rho_i = rho_1(|x(t_i)|)."""
        y, t, out = self.initial_state(), 0.0, {}
        for tb in sorted(set(STACK_TIMES) | set(TS) | {T1}):
            if tb > t:
                sol = solve_ivp(lambda s, z: self.rhs(s, z)[0], (t, tb), y, method="DOP853", rtol=1e-12, atol=1e-13)
                assert sol.success
                y, t = sol.y[:, -1], tb
            if tb in TS:
                out[tb] = (y[:2].copy(), self.theta_hat(t, y), self.rhs(t, y)[1])
            if tb in STACK_TIMES:
                q, dq, tau_f, Ydf, _ = self.split(y)
                self.Y.append(Ydf.copy())
                self.U.append(tau_f.copy())
                if self.law == "fsfb":
                    qd, dqd, _, _ = desired(t)
                    e, r = qd - q, dqd - dq + self.g["alpha"] * (qd - q)
                    self.rho.append(self.g["rho1"][0] + self.g["rho1"][1] * np.sqrt(e @ e + r @ r))
        return [np.array([out[t][k] for t in TS]) for k in range(3)]


LAWS = {
    "fsfb": (clx.controllers.FSFB, FSFB),
    "gradient": (clx.controllers.OFBGradient, GRADIENT),
    "composite": (clx.controllers.OFBComposite, COMPOSITE),
}


# composite (the most terms) in the default run; the other two behind slow for the default run's time
@pytest.mark.parametrize("law", [k if k == "composite" else pytest.param(k, marks=pytest.mark.slow) for k in LAWS])
def test_simulate_matches_independent_implementation(law):
    make, gains = LAWS[law]
    q_ref, th_ref, tau_ref = Loop(law, gains).run()
    sol = clx.simulate(clx.systems.TwoLinkPlanar(theta=THETA), make(**gains), clx.trajectories.SinusoidRamp(),
                       clx.Stack(times=STACK_TIMES), q0=jnp.asarray(Q0), theta_hat0=jnp.asarray(THETA_HAT0), t1=T1,
                       ts=TS, rtol=1e-11, atol=1e-12)
    assert int(sol.status) == 0 and bool(np.all(np.asarray(sol.stack_recorded)))
    assert np.max(np.abs(th_ref[-1] - THETA_HAT0)) > 0.05  # the estimate moved: the law is exercised
    np.testing.assert_allclose(sol.q, q_ref, rtol=1e-7, atol=1e-8)
    np.testing.assert_allclose(sol.theta_hat, th_ref, rtol=1e-7, atol=1e-8)
    np.testing.assert_allclose(sol.tau, tau_ref, rtol=1e-7, atol=1e-7)


def euler_run(loop: Loop, dt: float):
    """Forward Euler on ``loop``'s right-hand side, ``z_{k+1} = z_k + dt f(k dt, z_k)``, recording
    the stack (the loop's own tau_f, Y_df) at each t_i before the step that leaves it."""
    y, steps, out = loop.initial_state(), int(round(T1 / dt)), {}
    for k in range(steps + 1):
        t = k * dt
        on = lambda times: np.isclose(times, t, rtol=0.0, atol=1e-9 * dt)
        if np.any(on(TS)):
            out[float(TS[on(TS)][0])] = (y[:2].copy(), loop.theta_hat(t, y), loop.rhs(t, y)[1])
        if np.any(on(STACK_TIMES)):
            q, dq, tau_f, Ydf, _ = loop.split(y)
            loop.Y.append(Ydf.copy())
            loop.U.append(tau_f.copy())
            qd, dqd, _, _ = desired(t)
            e, r = qd - q, dqd - dq + loop.g["alpha"] * (qd - q)
            loop.rho.append(loop.g["rho1"][0] + loop.g["rho1"][1] * np.sqrt(e @ e + r @ r))
        if k < steps:
            y = y + dt * loop.rhs(t, y)[0]
    return [np.array([out[float(t)][k] for t in TS]) for k in range(3)]


def test_fixed_step_euler_matches_a_numpy_euler_loop():
    """``solver=diffrax.Euler(), dt0`` is the discrete-time loop, step for step: the same iterates
    as a numpy Euler loop of the same closed loop to 1e-12 (kn2 = 0: its lambda_d comes from each
    side's own offline filter solve, which agree to ~1e-10 only)."""
    import diffrax

    gains, dt = dict(FSFB, kn2=0.0), 0.005
    q_ref, th_ref, tau_ref = euler_run(Loop("fsfb", gains), dt)
    sol = clx.simulate(clx.systems.TwoLinkPlanar(theta=THETA), clx.controllers.FSFB(**gains),
                       clx.trajectories.SinusoidRamp(), clx.Stack(times=STACK_TIMES), q0=jnp.asarray(Q0),
                       theta_hat0=jnp.asarray(THETA_HAT0), t1=T1, ts=TS, solver=diffrax.Euler(), dt0=dt)
    assert int(sol.status) == 0 and int(sol.num_steps) == round(T1 / dt)
    assert np.max(np.abs(th_ref[-1] - THETA_HAT0)) > 0.05
    np.testing.assert_allclose(sol.q, q_ref, rtol=0.0, atol=1e-12)
    np.testing.assert_allclose(sol.theta_hat, th_ref, rtol=0.0, atol=1e-12)
    np.testing.assert_allclose(sol.tau, tau_ref, rtol=0.0, atol=1e-12)
    # against the continuous loop the Euler iterates are O(dt) off: a step-size choice is visible
    exact = clx.simulate(clx.systems.TwoLinkPlanar(theta=THETA), clx.controllers.FSFB(**gains),
                         clx.trajectories.SinusoidRamp(), clx.Stack(times=STACK_TIMES), q0=jnp.asarray(Q0),
                         theta_hat0=jnp.asarray(THETA_HAT0), t1=T1, ts=TS, rtol=1e-10, atol=1e-12)
    assert np.max(np.abs(np.asarray(exact.q) - q_ref)) > 1e-5


def test_theta_jacobian_is_the_hand_written_regressor():
    """``clx.systems.theta_jacobian`` of the dynamics (measured acceleration) is SPEC 1's Y."""
    system = clx.systems.TwoLinkPlanar(theta=np.ones(5))  # its own theta is never read
    q, dq, ddq = np.array([0.4, -1.1]), np.array([0.7, 0.2]), np.array([-0.3, 1.4])
    W = clx.systems.theta_jacobian(system, lambda m: m.dynamics(jnp.asarray(q), jnp.asarray(dq), jnp.asarray(ddq)))
    np.testing.assert_allclose(W, regressor(q, dq, ddq), rtol=1e-14, atol=1e-15)
