"""Benchmarks that measure the onboard stack against simulator truth (``pmpc bench``)."""

__all__: list[str] = []
