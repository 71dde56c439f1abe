"""The proof's Lyapunov step along one Theorem 1 run: where dV/dt first exceeds (VdotUpper)'s bound
-gamma |y|^2 after the stack completes, and the term of dV/dt that is largest there.

    python experiments/lyapunov_run.py [kn1 kn2]

Two-link planar arm, the sinusoid-ramp trajectory, FSFB with default gains and the given damping
gains, a fixed stack of 5 instants in [0.5, 2] s, t1 = 4 s (clx.simulation.LYAPUNOV_RULE)."""

import sys

import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)
import clx  # noqa: E402


def main(kn1: float = 0.1, kn2: float = 100.0) -> None:
    system, trajectory = clx.systems.TwoLinkPlanar(), clx.trajectories.SinusoidRamp()
    instants = np.linspace(0.5, 2.0, 5)
    ctrl = clx.controllers.FSFB(kn1=kn1, kn2=kn2)
    sol = clx.simulate(system, ctrl, trajectory, clx.Stack(times=jnp.asarray(instants)), q0=jnp.array([0.4, -0.3]),
                       theta_hat0=jnp.zeros(system.p), t1=4.0, ts=np.linspace(0.0, 4.0, 801), save_state=True,
                       rtol=1e-10, atol=1e-12)
    columns, _ = clx.simulation.lyapunov_metrics(ctrl, system, trajectory, sol, jnp.asarray(instants)[None])
    names = clx.simulation.lyapunov_names(ctrl, system, trajectory)[3:]
    at, term = float(columns["vdot_bound_violated_at"]), int(columns["vdot_breaking_term"])
    if np.isnan(at):
        print(f"kn1 = {kn1}, kn2 = {kn2}: dV/dt <= bound at every saved time after t = {instants[-1]} s (or no bound)")
    else:
        print(f"kn1 = {kn1}, kn2 = {kn2}: dV/dt > -gamma |y|^2 first at t = {at:.4g} s; largest term there: {names[term]}")


if __name__ == "__main__":
    main(*map(float, sys.argv[1:]))
