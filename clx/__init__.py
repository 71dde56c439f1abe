"""clx: adaptive controllers of Euler-Lagrange systems, simulated by the thousands in JAX."""

from . import controllers as controllers, systems as systems, trajectories as trajectories
from ._closed_loop import (
    ClosedLoopState as ClosedLoopState,
    closed_loop as closed_loop,
    closed_loop_vector_field as closed_loop_vector_field,
    desired as desired,
    measure as measure,
)
from ._simulate import STATUS_NAMES as STATUS_NAMES, Solution as Solution, Status as Status, simulate as simulate
from ._solver_choice import (
    DEFAULT_SOLVER as DEFAULT_SOLVER,
    SOLVERS as SOLVERS,
    auto_solver as auto_solver,
    closed_loop_arm_linear_part as closed_loop_arm_linear_part,
    closed_loop_linear_part as closed_loop_linear_part,
)
from ._solver import (
    ETDRK4 as ETDRK4,
    IMEXKenCarp as IMEXKenCarp,
    JacobianBlock as JacobianBlock,
    ModalOperator as ModalOperator,
    cl_operator as cl_operator,
    phi_functions as phi_functions,
)
from ._rosenbrock import Rodas5 as Rodas5
from ._jacobian_pattern import jacobian_pattern as jacobian_pattern
from ._stack import (
    CLTerm as CLTerm,
    Refresh as Refresh,
    Stack as Stack,
    StackMemory as StackMemory,
    filtered_desired_regressor as filtered_desired_regressor,
    information_matrix as information_matrix,
    lambda_min as lambda_min,
    stack_lambda_min as stack_lambda_min,
    stack_regressors as stack_regressors,
)
from ._metrics import (
    certified_rate as certified_rate,
    certified_rate_after as certified_rate_after,
    corrected_claim_metrics as corrected_claim_metrics,
    error_norm_about as error_norm_about,
    fitted_rate as fitted_rate,
    shifted_error_norm as shifted_error_norm,
    stack_residuals as stack_residuals,
    ultimate_bound as ultimate_bound,
    run_metrics as run_metrics,
    stack_fixed_point as stack_fixed_point,
    stack_floor as stack_floor,
    theorem_constant as theorem_constant,
)
from ._perturbation import Perturbation as Perturbation, PerturbationLevels as PerturbationLevels
from . import stats as stats

# Experiments live in clx.experiments; these three stay here for existing scripts.
from . import experiments as experiments
from .experiments import ConfigError as ConfigError, load_config as load_config, run_experiment as run_experiment

__version__ = "0.1.0"
