"""Reproduce the paper's experiments: ``kgrl reproduce`` (spec, sweep) and ``kgrl report`` (report)."""
