"""The config's sections about the report, pure data: ``report:`` (the folder's role among the
paper's experiments) and ``claim:`` (a user's own claim). The allowed values live in
``clx.report._roles``, which the report reads them by."""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from ..report._roles import EXPERIMENTS, PAPER_CLAIMS, USER_CLAIM_KINDS, VARIABLES
from ._sections import Strict


class ReportSection(Strict):
    """``report: {experiment, claim, label, in_hypotheses, variable}`` (``clx.report._roles``)."""

    experiment: Literal[EXPERIMENTS]
    claim: Literal[PAPER_CLAIMS] | None = None
    label: str | None = Field(None, min_length=1)
    in_hypotheses: bool | None = None
    variable: Literal[VARIABLES] | None = None


class ClaimSection(Strict):
    """``claim: {kind, rate | bound, statement}``: what the user's law claims on this config's batch.

    ``exponential`` needs ``rate`` (1/s: ``|e|`` decays at least this fast), ``ultimately_bounded``
    needs ``bound`` (rad: ``|e(t1)|`` at most this); ``asymptotic`` (``|e| -> 0``) and
    ``parameter_convergence`` (``theta_hat -> theta``) take neither."""

    kind: Literal[tuple(USER_CLAIM_KINDS)]
    statement: str = ""
    rate: float | None = Field(None, gt=0)
    bound: float | None = Field(None, gt=0)

    @model_validator(mode="after")
    def _parameters(self):
        need = USER_CLAIM_KINDS[self.kind]
        for name in ("rate", "bound"):
            given = getattr(self, name) is not None
            if name == need and not given:
                raise ValueError(f"a claim of kind {self.kind} needs {name} (> 0)")
            if name != need and given:
                raise ValueError(f"{name} belongs to a claim of kind "
                                 f"{next(k for k, v in USER_CLAIM_KINDS.items() if v == name)}, not {self.kind}")
        return self
