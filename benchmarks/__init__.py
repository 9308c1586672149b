"""Speed, memory and scaling studies; `python -m benchmarks [--quick]` (figures in benchmarks/results/)."""
