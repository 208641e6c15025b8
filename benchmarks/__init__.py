"""Throughput benchmarks of mjx_gait (run as `python -m benchmarks.<name>`; see benchmarks/README.md)."""
