"""Benchmark suites behind ``volpose bench``."""
