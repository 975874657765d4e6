"""Benchmarks run by `hawkeye bench NAME`: each module has run(quick: bool)."""
