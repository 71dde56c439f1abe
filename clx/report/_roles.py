"""What a results folder can be to the report, as the config's ``report:`` and ``claim:`` sections
name it (one home: the schema validates against these, the report reads them).

``report:`` places a folder among the paper's experiments::

    report: {experiment: rates | baseline | semiglobal | stack | robustness,
             claim: thm1 | thm2 | thm3 (the theorem it is evidence for; default: the law's own ``theorem``),
             label: str (its row name; default: the config's name),
             in_hypotheses: bool (its gains are declared inside the theorem's conditions),
             variable: placement | k_theta | theta_hat0 | refresh | radius | <a perturbation level>
                       (what the folder varies, for the stack and robustness sections)}

A folder without one is a *user's* folder: the report gives it a section of its own, judged on the
claim its config declares (``claim:``, rules in ``clx.report._verdicts_user``) or its law's ``theorem``.
"""

from __future__ import annotations

EXPERIMENTS = ("rates", "baseline", "semiglobal", "stack", "robustness")
PAPER_CLAIMS = ("thm1", "thm2", "thm3")
VARIABLES = ("placement", "k_theta", "theta_hat0", "refresh", "radius",
             "noise_rms", "disturbance_max", "coulomb", "drift")  # the last four: the robustness levels

# A user's claim: kind -> the parameter it needs (None: none). Rules in clx.report._verdicts_user.
USER_CLAIM_KINDS = {"exponential": "rate", "asymptotic": None, "ultimately_bounded": "bound",
                    "parameter_convergence": None}
