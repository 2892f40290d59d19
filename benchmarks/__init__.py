"""kgrl's benchmarks: speed, cost, sample efficiency, and the measurements behind the docs' records.

Run from the repository root: ``python -m benchmarks`` lists them; ``python -m benchmarks NAME run [options]``
runs one and ``python -m benchmarks NAME report [options]`` writes its report (:mod:`benchmarks.harness`).
Results go under ``bench-results/`` unless an ``--out`` says otherwise.
"""
