"""Test-suite configuration: float64 everywhere (reference comparisons need it)."""

import jax

jax.config.update("jax_enable_x64", True)
