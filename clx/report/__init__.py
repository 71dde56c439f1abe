"""The report over results folders: recorded facts in, verdicts, text and figures out. It reads
what the runs recorded and never simulates."""

from ._report import report as report
from ._radius import radius_section as radius_section, radius_verdict as radius_verdict
