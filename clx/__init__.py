"""clx: adaptive controllers of Euler-Lagrange systems, simulated by the thousands in JAX.

The layers, each a subpackage with its public names in its ``__init__`` (imports run downwards;
the import-linter contract in ``pyproject.toml`` checks it):

    systems, trajectories, stacks   the plant, the desired motion, the CL history stack
    controllers                     the law contract, the paper's laws, baselines, gain conditions
    solvers                         ODE solvers built for the closed loop's structure
    simulation                      one run: closed loop, segmented solve, metrics, sharding
    stats                           confidence statements (numpy/scipy only)
    results                         the results folder's format
    report                          verdicts, text and figures from recorded results
    experiments                     configs, plans, batched runs, the chunk store, scale-out
    cli                             the ``clx`` command
"""

from ._parent import die_with_named_parent

die_with_named_parent()  # a spawned worker: before the seconds of importing jax (clx._parent)

from ._caches import clear_caches as clear_caches  # noqa: E402
from . import controllers as controllers, solvers as solvers, stacks as stacks, systems as systems  # noqa: E402
from . import trajectories as trajectories
from . import simulation as simulation
from .simulation import (
    STATUS_NAMES as STATUS_NAMES,
    ClosedLoopState as ClosedLoopState,
    DEFAULT_SOLVER as DEFAULT_SOLVER,
    Perturbation as Perturbation,
    PerturbationLevels as PerturbationLevels,
    SOLVERS as SOLVERS,
    Solution as Solution,
    Status as Status,
    auto_solver as auto_solver,
    certified_rate as certified_rate,
    certified_rate_after as certified_rate_after,
    closed_loop as closed_loop,
    closed_loop_vector_field as closed_loop_vector_field,
    corrected_claim_metrics as corrected_claim_metrics,
    desired as desired,
    error_norm_about as error_norm_about,
    fitted_rate as fitted_rate,
    measure as measure,
    run_metrics as run_metrics,
    shifted_error_norm as shifted_error_norm,
    simulate as simulate,
    stack_fixed_point as stack_fixed_point,
    stack_floor as stack_floor,
    stack_residuals as stack_residuals,
    theorem_constant as theorem_constant,
    ultimate_bound as ultimate_bound,
)
from .stacks import (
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
from . import stats as stats
from . import results as results, report as report
from . import experiments as experiments
from .experiments import ConfigError as ConfigError, load_config as load_config, run_experiment as run_experiment

__version__ = "0.1.0"
