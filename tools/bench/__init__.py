"""Benchmarks, one module per part, each with ``run(quick) -> dict`` (`servotune bench`)."""
