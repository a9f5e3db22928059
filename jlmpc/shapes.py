"""Array annotations shared by the public types (jaxtyping; checked by the test suite).

`Arr` is a JAX or NumPy array: the library's types hold either (host solvers return NumPy,
JAX solvers JAX arrays). Shapes are written as jaxtyping strings, e.g.
`Float[Arr, "*batch nz"]`; a leading `*batch` is the axis that `vmap` or a batched solve adds.
"""

from __future__ import annotations

import jax
import numpy as np
from jaxtyping import Bool, Float, Int, Shaped

Arr = jax.Array | np.ndarray

__all__ = ["Arr", "Bool", "Float", "Int", "Shaped"]
