"""Which solver a run uses: the names in ``SOLVERS``, the ``"auto"`` rule, and the closed
loop's structured linear parts that the structured solvers (``IMEXKenCarp``, ``ETDRK4``) are
bound to (``Rodas5`` needs none)."""

import diffrax
import equinox as eqx
import jax
import jax.tree_util as jtu
import numpy as np

from ._closed_loop import ClosedLoopState
from ..controllers._controller import AbstractController
from .._misc import is_concrete
from ..solvers._rk import unrolled
from ..solvers._rosenbrock import Rodas5
from ..solvers._imex import ETDRK4, IMEXKenCarp, JacobianBlock, cl_operator


def closed_loop_linear_part(t, s: ClosedLoopState, args) -> ClosedLoopState:
    """The CL term's linear block ``L`` of the closed loop at a segment's start, for ``ETDRK4`` and
    ``IMEXKenCarp``: a ``ModalOperator`` at the controller-state leaf named by
    ``controller.cl_gain`` (``None`` elsewhere, and everywhere for a law that does not expose it)."""
    _, controller, _, cl = args[:4]
    gains = controller.cl_gain(s.ctrl)
    if gains is None:
        ctrl = jtu.tree_map(lambda _: None, s.ctrl)
    else:
        ctrl = jtu.tree_map(lambda G: cl_operator(controller.k_theta, G, cl.A), gains)
    return ClosedLoopState(q=None, dq=None, tau_f=None, Y_df=None, ctrl=ctrl)


def closed_loop_arm_linear_part(t, s: ClosedLoopState, args) -> ClosedLoopState:
    """``closed_loop_linear_part`` plus the arm's state ``(q, dq)`` and the torque filter ``tau_f``
    as one ``JacobianBlock``, for ``IMEXKenCarp``: the feedback mode ``-M(q)^-1 (K_r + v_r + ...)``
    is taken implicitly with its forcing (the ``"kencarp5_arm"`` solver, for large damping gains
    such as ``k_n1``, ``k_n2`` inside (kn01)/(kn02), where ``"rodas5"`` is faster and stalls on no
    draw: benchmarks/notes.md, sixth round). Each member is needed there:
    with ``dq`` alone, ``q`` is a stiff forcing of ``dq`` through ``v_r alpha e`` (2 of 8 runs of
    that config stalled at max_steps); with ``(q, dq)``, ``tau_f`` follows ``v_r r`` (3 of 64)."""
    ops = closed_loop_linear_part(t, s, args)
    for where in (lambda c: c.q, lambda c: c.dq, lambda c: c.tau_f):
        ops = eqx.tree_at(where, ops, JacobianBlock(), is_leaf=lambda x: x is None)
    return ops


SOLVERS = ("auto", "etdrk4", "euler", "kencarp5", "kencarp5_arm", "kencarp4", "rodas5", "rodas5p", "tsit5")

FIXED_STEP_SOLVERS = ("euler",)  # the names without an error estimate: constant steps of dt0


DEFAULT_SOLVER = "auto"  # why: benchmarks/notes.md, "The solver (issue 9)" sections


def auto_solver(controller: AbstractController, ctrl_state) -> str:
    """The ``"auto"`` choice: ``"kencarp5"`` for a law that exposes its CL block through
    ``cl_gain`` (at the default gains 1.07-1.46x faster than Tsit5 on 20-s runs, 0.89x on 8-s
    ones; stiffness-insensitive in ``k_theta`` and ``Gamma``: benchmarks/notes.md, third round),
    ``"tsit5"`` for one that does not or whose ``k_theta`` is
    concretely zero (there KenCarp5 would run its 8-stage explicit part alone, where Tsit5 needs 6
    evaluations a step). ``ctrl_state``: the law's initial state, or its shapes
    (``jax.ShapeDtypeStruct``s): only the structure of ``cl_gain(ctrl_state)`` is read. A traced
    ``k_theta`` (a sampled gain under ``vmap``) counts as non-zero."""
    k_theta = getattr(controller, "k_theta", None)
    no_cl = k_theta is not None and is_concrete(k_theta) and not np.any(np.asarray(k_theta))
    exposes_cl = bool(jtu.tree_leaves(jax.eval_shape(controller.cl_gain, ctrl_state)))
    return "kencarp5" if exposes_cl and not no_cl else "tsit5"


def resolve_solver(solver, controller: AbstractController | None = None, init_state=None) -> diffrax.AbstractSolver:
    """``None``: ``DEFAULT_SOLVER``. ``"auto"``: ``auto_solver(controller, ...)`` on the shapes of
    ``init_state()`` (a function giving the law's initial state, traced abstractly).
    ``"kencarp5"``: ``IMEXKenCarp`` with the closed loop's CL operator implicit (the choice for
    stiff CL gains); ``"kencarp5_arm"``: the arm's ``(q, dq, tau_f)`` block implicit too;
    ``"rodas5"``, ``"rodas5p"``: ``Rodas5``, the whole loop's Jacobian each step (the fewest
    steps, insensitive to every stiff gain, for any law: the choice for large damping gains; a
    step costs ~8.5 KenCarp5 steps); ``"kencarp4"``, ``"etdrk4"``: the other structured solvers;
    ``"tsit5"``: explicit Tsit5; ``"euler"``: forward Euler on constant steps (``dt0``). A diffrax solver is used as given (explicit RK tableaus with
    unrolled stages); an unbound ``IMEXKenCarp`` or ``ETDRK4`` gets the closed loop's operator."""
    if solver is None or isinstance(solver, str):
        name = DEFAULT_SOLVER if solver is None else solver.lower()
        if name not in SOLVERS:
            raise ValueError(f"solver must be one of {SOLVERS} or a diffrax solver, got {solver!r}")
        if name == "auto":
            if controller is None:
                raise ValueError('solver "auto" needs the controller and its initial state')
            name = auto_solver(controller, jax.eval_shape(init_state))
        if name == "etdrk4":
            solver = ETDRK4()
        elif name.startswith("rodas"):
            return Rodas5(variant=name)
        elif name == "kencarp5_arm":
            return IMEXKenCarp(linear_part=closed_loop_arm_linear_part, variant=5)
        elif name.startswith("kencarp"):
            solver = IMEXKenCarp(variant=int(name[-1]))
        elif name == "euler":
            return diffrax.Euler()
        else:
            solver = diffrax.Tsit5()
    if isinstance(solver, ETDRK4) and solver.linear_part is None:
        return ETDRK4(linear_part=closed_loop_linear_part)
    if isinstance(solver, IMEXKenCarp) and solver.linear_part is None:
        return IMEXKenCarp(linear_part=closed_loop_linear_part, variant=solver.variant)
    return unrolled(solver)
