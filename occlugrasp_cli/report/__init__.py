"""Reports: text summaries now; figures and HTML from cached artifacts as the stages land."""

from .text import format_info

__all__ = ["format_info"]
