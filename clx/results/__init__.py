"""The results folder's format, read by the experiment runner and the report alike: chunk files,
the summary table, run sessions, and the merged histograms."""

from ._histograms import histogram_quantiles as histogram_quantiles
from ._store import pending_chunks as pending_chunks, read_summary as read_summary
