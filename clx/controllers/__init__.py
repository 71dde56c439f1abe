"""Adaptive controllers: the paper's three laws and the baselines of SPEC section 6."""

from ._baselines import ICL as ICL, AccelCL as AccelCL, ICLState as ICLState, NoCL as NoCL, SlotineLi as SlotineLi

from ._conditions import thm1_gamma as thm1_gamma
from ._controller import (
    AbstractController as AbstractController,
    Desired as Desired,
    Filters as Filters,
    Measurement as Measurement,
    RecordEvent as RecordEvent,
)
from ._gains import (
    StackConstants as StackConstants,
    damping_lower_bounds as damping_lower_bounds,
    from_gain_conditions as from_gain_conditions,
    ofb_gains as ofb_gains,
)
from ._paper_laws import (
    FSFB as FSFB,
    AbstractGradientCL as AbstractGradientCL,
    OFBComposite as OFBComposite,
    OFBGradient as OFBGradient,
)
