"""Thesis reproductions and benchmarks; nothing in `jlmpc/`, `rollouts/` or `tests/` imports
this package."""
