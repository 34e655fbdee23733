"""Research studies built on the library: accuracy trade-offs, stability, benchmarks."""
