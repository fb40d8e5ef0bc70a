"""Measurement quality checks before fitting: :func:`inspect` and its report.

The modules, one concern each: ``local`` (the robust local model of the log values, also
the robust losses' MAD scale), ``reciprocity`` (pairs and their swaps), ``noise`` (noise
floor, quantisation), ``outliers``, ``coverage`` (the (θh, θd) plane, the mirror
sampling), ``locate`` (file line and column of a sample), ``report`` (findings, advice,
table, JSON), ``figures``.
"""

from .report import Finding, InspectionReport, inspect

__all__ = ["Finding", "InspectionReport", "inspect"]
