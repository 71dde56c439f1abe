"""The closed loop as an ODE: plant + torque and regressor filters + the law's own state, its
vector field, the sensors and the desired signals a law is given."""

import equinox as eqx
import jax
import jax.numpy as jnp

from ..controllers._controller import AbstractController, Desired, Filters, Measurement
from ..systems._system import AbstractSystem
from ..trajectories._trajectory import AbstractTrajectory
from .._types import JointVector, Regressor
from ._saturation import saturate


class ClosedLoopState(eqx.Module):
    """ODE state: plant ``q, dq``, filters ``tau_f, Y_df`` and the controller's own state."""

    q: JointVector
    dq: JointVector
    tau_f: JointVector
    Y_df: Regressor
    ctrl: object


def desired(system: AbstractSystem, trajectory: AbstractTrajectory, t, with_rate: bool) -> Desired:
    """Desired signals at ``t``; ``d/dt Y_d`` by jvp through the trajectory and the regressor."""

    def regressor_at(s):
        qd, dqd, ddqd = trajectory.derivatives(s, 2)
        return system.regressor(qd, dqd, ddqd), (qd, dqd, ddqd)

    t = jnp.asarray(t, dtype=jnp.result_type(float))
    if with_rate:
        Yd, dYd, (qd, dqd, ddqd) = jax.jvp(regressor_at, (t,), (jnp.ones_like(t),), has_aux=True)
    else:
        (Yd, (qd, dqd, ddqd)), dYd = regressor_at(t), None
    return Desired(qd=qd, dqd=dqd, ddqd=ddqd, Yd=Yd, dYd=dYd)


def measure(controller: AbstractController, q, dq, t=None, perturbation=None) -> Measurement:
    """The sensors: an output-feedback controller is never given the velocity."""
    if perturbation is not None:  # sensor noise (clx.simulation._perturbation.Perturbation)
        q, dq = perturbation.sensed(t, q, dq)
    return Measurement(q=q, dq=dq if controller.uses_velocity else None)


def initial_controller_state(system, controller, trajectory, q0, dq0, theta_hat0, perturbation=None):
    """The law's state at ``t = 0`` from the first measurement and the desired signals."""
    des0 = desired(system, trajectory, 0.0, controller.needs_regressor_rate)
    return controller.init(measure(controller, q0, dq0, 0.0, perturbation), des0, theta_hat0)


def closed_loop(t, s: ClosedLoopState, args, perturbation=None, torque_limit=None
                ) -> tuple[ClosedLoopState, JointVector, Desired]:
    """Time derivative of the closed-loop state, with the torque and desired signals at ``t``
    (``torque_limit``: the actuators' limits, ``clx.simulation._saturation``; the torque returned,
    filtered and applied is the limited one)."""
    system, controller, trajectory, cl = args
    des = desired(system, trajectory, t, controller.needs_regressor_rate)
    meas = measure(controller, s.q, s.dq, t, perturbation)
    tau, d_ctrl = controller.control(t, s.ctrl, meas, des, Filters(s.tau_f, s.Y_df), cl)
    tau = saturate(tau, torque_limit)
    if perturbation is None:
        ddq = system.forward_dynamics(s.q, s.dq, tau)
    else:  # disturbance, Coulomb friction, parameter drift
        ddq = perturbation.forward_dynamics(t, system, s.q, s.dq, tau)
    beta = controller.filter_gain()
    ds = ClosedLoopState(q=s.dq, dq=ddq, tau_f=beta * (tau - s.tau_f), Y_df=beta * (des.Yd - s.Y_df), ctrl=d_ctrl)
    return ds, tau, des


def closed_loop_vector_field(t, s, args):
    return closed_loop(t, s, args[:4], *args[4:])[0]  # args[4:]: the optional perturbation, torque limit
