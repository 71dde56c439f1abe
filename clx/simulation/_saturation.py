"""Actuator saturation: the torque the plant receives when each joint's actuator is limited.

``saturate(tau, limit) = clip(tau, -limit, limit)`` entry by entry. The law computes ``tau`` as if
unlimited; the plant, the torque filter ``tau_f`` (so the stack's ``U_i``) and the saved ``tau`` see
the limited torque, as a real arm's measured torque would. ``limit = None`` is no limit: the loop
is the unlimited one, bit for bit. A bounded actuator against an unstable or fast-moving plant is
what makes a region of attraction finite.
"""

import jax.numpy as jnp
import numpy as np

from .._misc import is_concrete
from .._types import Array, Float, JointVector


def saturate(tau: JointVector, limit: Float[Array, "*n"] | None) -> JointVector:
    """``tau`` clipped to ``[-limit, limit]`` per joint (``limit``: a number or one per joint, > 0)."""
    if limit is None:
        return tau
    limit = jnp.asarray(limit, tau.dtype)
    return jnp.clip(tau, -limit, limit)


def checked_torque_limit(limit, n: int, dtype):
    """``limit`` as an array of ``dtype`` (None stays None); ``ValueError`` unless it is a number or
    one per joint and (when concrete) every entry is ``> 0``."""
    if limit is None:
        return None
    limit = jnp.asarray(limit, dtype)
    if limit.shape not in ((), (n,)):
        raise ValueError(f"torque_limit must be a number or one per joint ({n}), got shape {limit.shape}")
    if is_concrete(limit) and not bool(jnp.all(limit > 0)):
        raise ValueError(f"torque_limit must be > 0, got {np.asarray(limit).tolist()}")
    return limit
