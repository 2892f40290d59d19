"""kgrl benchmarks: training throughput, knowledge cost and sample efficiency.

Run from the repository root: ``python -m benchmarks [throughput|knowledge|sample-efficiency|all] [options]``.
Every benchmark prints a table and writes a JSON file under ``bench-results/``.
"""
