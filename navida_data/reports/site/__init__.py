"""A static HTML report of a dataset (``navida-data report``) and an episode export to Rerun."""

from navida_data.reports.site.build import ReportConfig, ReportResult, build_report

__all__ = ["ReportConfig", "ReportResult", "build_report"]
