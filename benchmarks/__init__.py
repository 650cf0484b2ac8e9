"""Benchmarks against peer implementations (`mmppi bench --peers`)."""
