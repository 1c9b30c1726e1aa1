"""Reports: text summaries for terminals, and the ``report`` stage: one self-contained HTML page per
session, run or trial set, and a Foxglove-viewable MCAP of the 3-D results."""

from .errors import ReportError
from .stage import KINDS, REPORT_SCHEMA, ReportResult, make_report, report_kind
from .text import format_info

__all__ = [
    "KINDS",
    "REPORT_SCHEMA",
    "ReportError",
    "ReportResult",
    "format_info",
    "make_report",
    "report_kind",
]
