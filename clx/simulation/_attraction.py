"""The region-of-attraction criterion, apart from the parameter floor (issue 27): one home.

A run is *attracted* when it completes (status ok) and its tracking error enters and stays in the
ball ``|e(t)| <= ball`` over every saved ``t >= settle_time``. The ball is the config's
(``success.attraction``), chosen above the residual tracking error the CL parameter floor leaves
(a few ``1e-3`` rad for the paper's laws), so a run that converges to that floor counts as
attracted, and a run that diverges, stalls (saturated torque) or is still far at ``settle_time``
does not. It is reported per run beside the config's ``success`` (the final-error thresholds,
which the floor can fail).
"""

import jax.numpy as jnp

from .._types import Array, Bool, Float, Int, Scalar


def attraction_metrics(ts: Float[Array, " T"], e_norm: Float[Array, " T"], status: Int[Array, ""], *,
                       ball: float, settle_time: float) -> dict[str, Scalar | Bool[Array, ""]]:
    """``{attracted, e_tail_max}``: ``e_tail_max = max |e(t)|`` over the saved ``t >= settle_time``
    (NaN for a failed run or when no saved time reaches it) and ``attracted = status ok and
    e_tail_max <= ball`` (traceable)."""
    after = ts >= settle_time
    tail = jnp.max(jnp.where(after, e_norm, -jnp.inf))
    valid = (status == 0) & jnp.any(after) & jnp.all(jnp.isfinite(jnp.where(after, e_norm, 0.0)))
    e_tail_max = jnp.where(valid, tail, jnp.nan)
    return dict(attracted=valid & (tail <= ball), e_tail_max=e_tail_max)
