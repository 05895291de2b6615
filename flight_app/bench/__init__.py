"""Benchmarks behind `flight-app bench ...`: they print figures and never assert timings."""
