"""jlmpc: Learning Model Predictive Control (Rosolia, 2019) in JAX."""

__version__ = "0.1.0"
