"""Test-suite configuration: float64 everywhere (reference comparisons need it), and strict
dtype and rank promotion (as diffrax's test suite): an implicit promotion in the library is
an error. (The one exception is inside MJX, third-party code: `rollouts.envs.car`
calls it under standard promotion, `mjx_promotion`.)"""

import jax

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_rank_promotion", "raise")
jax.config.update("jax_numpy_dtype_promotion", "strict")
