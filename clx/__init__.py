"""clx: adaptive controllers of Euler-Lagrange systems, simulated by the thousands in JAX."""

from . import controllers as controllers, systems as systems, trajectories as trajectories
from ._simulate import (
    STATUS_NAMES as STATUS_NAMES,
    ClosedLoopState as ClosedLoopState,
    Solution as Solution,
    Status as Status,
    closed_loop as closed_loop,
    SOLVERS as SOLVERS,
    closed_loop_linear_part as closed_loop_linear_part,
    closed_loop_vector_field as closed_loop_vector_field,
    desired as desired,
    simulate as simulate,
)
from ._solver import (
    ETDRK4 as ETDRK4,
    IMEXKenCarp as IMEXKenCarp,
    ModalOperator as ModalOperator,
    cl_operator as cl_operator,
    phi_functions as phi_functions,
)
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

__version__ = "0.1.0"
from ._metrics import (
    certified_rate as certified_rate,
    fitted_rate as fitted_rate,
    run_metrics as run_metrics,
    stack_fixed_point as stack_fixed_point,
    stack_floor as stack_floor,
    theorem_constant as theorem_constant,
)
from ._config import ConfigError as ConfigError, ExperimentConfig as ExperimentConfig, load_config as load_config
from ._montecarlo import make_plan as make_plan, merge_results as merge_results, run_chunk as run_chunk, run_experiment as run_experiment
