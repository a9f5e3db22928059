"""Helpers shared by the tests (no test functions here)."""

from __future__ import annotations

import logging

import jax


class _Counter(logging.Handler):
    def __init__(self):
        super().__init__()
        self.count = 0

    def emit(self, record):
        if "Finished XLA compilation" in record.getMessage():
            self.count += 1


def compilations(fn, *args, **kwargs) -> int:
    """How many XLA compilations one call of fn(*args, **kwargs) triggers (jax.log_compiles)."""
    handler = _Counter()
    logger = logging.getLogger("jax")
    logger.addHandler(handler)
    try:
        with jax.log_compiles():
            jax.block_until_ready(fn(*args, **kwargs))
    finally:
        logger.removeHandler(handler)
    return handler.count
