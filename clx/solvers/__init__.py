"""ODE solvers built for the closed loop's structure (diffrax solvers): IMEX Kennedy-Carpenter
and ETDRK4 on the CL term's linear block, a structured Rosenbrock, the lock-step batch."""

from ._imex import (
    ETDRK4 as ETDRK4,
    IMEXKenCarp as IMEXKenCarp,
    JacobianBlock as JacobianBlock,
    ModalOperator as ModalOperator,
    cl_operator as cl_operator,
    phi_functions as phi_functions,
)
from ._jacobian_pattern import jacobian_pattern as jacobian_pattern
from ._rosenbrock import Rodas5 as Rodas5
