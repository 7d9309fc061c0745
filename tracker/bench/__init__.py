"""Benchmarks behind `tracker bench`: each prints a table. Not imported by the runtime."""
