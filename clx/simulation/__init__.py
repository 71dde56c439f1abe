"""One closed-loop run: the ODE, the solve in segments between recording instants, the solver
choice, perturbations, per-run metrics, device sharding of a batch, and the checks a user's own
law or trajectory passes before it runs."""

from ._closed_loop import (
    ClosedLoopState as ClosedLoopState,
    closed_loop as closed_loop,
    closed_loop_vector_field as closed_loop_vector_field,
    desired as desired,
    measure as measure,
)
from ._lyapunov import LYAPUNOV_RULE as LYAPUNOV_RULE, lyapunov_metrics as lyapunov_metrics, lyapunov_names as lyapunov_names
from ._decay import (
    MEASUREMENT_RULES as MEASUREMENT_RULES,
    decay_fit as decay_fit,
    decay_rate as decay_rate,
    envelope_reveal_time as envelope_reveal_time,
    envelope_violation_time as envelope_violation_time,
    paper_rate as paper_rate,
    settled_level as settled_level,
)
from ._metrics import (
    certified_rate as certified_rate,
    certified_rate_after as certified_rate_after,
    corrected_claim_metrics as corrected_claim_metrics,
    error_norm_about as error_norm_about,
    fitted_rate as fitted_rate,
    run_metrics as run_metrics,
    shifted_error_norm as shifted_error_norm,
    stack_fixed_point as stack_fixed_point,
    stack_floor as stack_floor,
    stack_residuals as stack_residuals,
    theorem_constant as theorem_constant,
    ultimate_bound as ultimate_bound,
)
from ._perturbation import Perturbation as Perturbation, PerturbationLevels as PerturbationLevels
from ._sharding import batch_sharding as batch_sharding, shard_batch as shard_batch, sharded_vmap as sharded_vmap
from ._simulate import STATUS_NAMES as STATUS_NAMES, Solution as Solution, Status as Status, simulate as simulate
from ._solver_choice import (
    DEFAULT_SOLVER as DEFAULT_SOLVER,
    SOLVERS as SOLVERS,
    auto_solver as auto_solver,
    closed_loop_arm_linear_part as closed_loop_arm_linear_part,
    closed_loop_linear_part as closed_loop_linear_part,
)
from ._user_check import (
    UserCodeError as UserCodeError,
    check_user_controller as check_user_controller,
    check_user_trajectory as check_user_trajectory,
)
