"""Confidence statements for Monte Carlo verdicts: exact binomial intervals, sample sizes,
quantile intervals and region-of-attraction maps (numpy/scipy/pandas, no JAX)."""

from ._confidence import (
    DEFAULT_CONFIDENCE as DEFAULT_CONFIDENCE,
    RADIUS_RULES as RADIUS_RULES,
    binomial_ci as binomial_ci,
    certified_radius as certified_radius,
    chernoff_sample_size as chernoff_sample_size,
    fraction_ci as fraction_ci,
    order_statistic_ranks as order_statistic_ranks,
    quantile_interval as quantile_interval,
    quantile_intervals as quantile_intervals,
    roa_grid as roa_grid,
    smallest_clearing_batch as smallest_clearing_batch,
    zero_failure_bound as zero_failure_bound,
    zero_failure_sample_size as zero_failure_sample_size,
)
from ._radius_search import (
    ProbeRecord as ProbeRecord,
    RadiusResult as RadiusResult,
    probe_passes as probe_passes,
    search_radius as search_radius,
)
