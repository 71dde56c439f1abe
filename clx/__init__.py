"""clx: adaptive controllers of Euler-Lagrange systems, simulated by the thousands in JAX."""

from . import controllers as controllers, systems as systems, trajectories as trajectories
from ._simulate import (
    STATUS_NAMES as STATUS_NAMES,
    ClosedLoopState as ClosedLoopState,
    Solution as Solution,
    Status as Status,
    closed_loop as closed_loop,
    closed_loop_vector_field as closed_loop_vector_field,
    desired as desired,
    simulate as simulate,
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
from ._config import ConfigError as ConfigError, ExperimentConfig as ExperimentConfig, load_config as load_config
from ._montecarlo import make_plan as make_plan, merge_results as merge_results, run_chunk as run_chunk, run_experiment as run_experiment
