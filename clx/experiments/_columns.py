"""The per-sample columns of the summary table that the measurement writes (one home: the
measurement lays them out, the sampling keeps a gain's column from shadowing them)."""

METRIC_COLUMNS = ("e_final", "theta_tilde_final", "rate_e", "rate_theta", "rate_y", "certified_rate")
# SPEC section 7's corrected claims, about the CL fixed point theta* (``corrected_claim_metrics``)
CORRECTED_COLUMNS = ("theta_star_error_final", "rate_theta_star", "certified_rate_star", "theta_star_floor",
                     "ultimate_bound", "t_reach_star", "rate_reach_star", "theta_star_tol")
# Rates judged against the theorem's own rate (clx/simulation/_decay.py)
THEOREM_COLUMNS = ("decay_rate_e", "decay_rate_theta", "decay_rate_y", "rate_theorem", "envelope_violated_at",
                   "envelope_margin", "y_settled", "envelope_reveal_time")
# The paper's lemma along the runs and the a-priori floor bound (clx/simulation/_lemma.py)
LEMMA_COLUMNS = ("omega_ratio_max", "lemma_margin_own", "lemma_margin_appendix", "apriori_bound_own",
                 "apriori_bound_appendix")
# The proof's Lyapunov step along the runs, with ``output.lyapunov`` (clx/simulation/_lyapunov.py)
LYAPUNOV_COLUMNS = ("vdot_bound_violated_at", "vdot_breaking_term")
FLOAT_COLUMNS = (METRIC_COLUMNS + ("kappa", "lambda_min_stack", "stack_floor", "y0_norm", "e_max", "t_end")
                 + CORRECTED_COLUMNS + THEOREM_COLUMNS + LEMMA_COLUMNS)
# The region's criterion (clx/simulation/_attraction.py), only with success.attraction
ATTRACTION_COLUMNS = ("attracted", "e_tail_max")
INITIAL_COLUMNS = ("e0", "theta_tilde0")  # |e(0)|, |theta_tilde(0)|: the region-of-attraction axes
# Columns of the summary table that a gain's column must not shadow (it is renamed gain_<name>).
RESERVED_COLUMNS = (METRIC_COLUMNS + CORRECTED_COLUMNS + THEOREM_COLUMNS + LEMMA_COLUMNS + LYAPUNOV_COLUMNS
                    + ATTRACTION_COLUMNS + ("sample", "status", "kappa", "success", "assumption1", "grid_point",
                                            "ultimate_bound_holds"))
