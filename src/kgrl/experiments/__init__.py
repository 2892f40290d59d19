"""Experiments: presets, run configuration, the training runner."""
