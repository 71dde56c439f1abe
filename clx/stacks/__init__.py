"""The concurrent-learning history stack: recording instants, the filtered desired regressor at
them, the recorded memory, the recording policies that fill it and the CL term a law reads."""

from ._policy import (
    AbstractRecordingPolicy as AbstractRecordingPolicy,
    FixedInstants as FixedInstants,
    SingularValueMax as SingularValueMax,
    SlidingWindow as SlidingWindow,
    StackEntry as StackEntry,
    ThresholdNovelty as ThresholdNovelty,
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
