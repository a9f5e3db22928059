"""Input checks, run in Python before any tracing. Each error names the argument, what was
expected and what came."""

from __future__ import annotations

import numpy as np


def _is_tracer(x) -> bool:
    import jax

    return isinstance(x, jax.core.Tracer)


def check_shape(name: str, value, shape: tuple, where: str = "") -> None:
    """`shape` entries may be None (any size)."""
    got = np.shape(value)
    ok = len(got) == len(shape) and all(s is None or s == g for s, g in zip(shape, got))
    if not ok:
        exp = "(" + ", ".join("*" if s is None else str(s) for s in shape) + \
              ("," if len(shape) == 1 else "") + ")"
        prefix = f"{where}: " if where else ""
        raise ValueError(f"{prefix}argument {name!r} must have shape {exp}, got {tuple(got)}")


def check_float(name: str, value, where: str = "") -> None:
    dtype = np.asarray(value).dtype if not _is_tracer(value) else value.dtype
    if not np.issubdtype(dtype, np.floating):
        prefix = f"{where}: " if where else ""
        raise ValueError(f"{prefix}argument {name!r} must have a floating dtype "
                         f"(float32 or float64), got {dtype}")


def check_finite(name: str, value, where: str = "") -> None:
    if _is_tracer(value):
        return
    if not np.all(np.isfinite(np.asarray(value))):
        prefix = f"{where}: " if where else ""
        raise ValueError(f"{prefix}argument {name!r} must be finite (no NaN or inf)")


def check_psd(name: str, value, where: str = "", definite: bool = False) -> None:
    """Symmetric positive semidefinite (or definite) check on a concrete matrix."""
    if _is_tracer(value):
        return
    M = np.asarray(value, dtype=np.float64)
    prefix = f"{where}: " if where else ""
    if not np.allclose(M, M.T, rtol=1e-9, atol=1e-12):
        raise ValueError(f"{prefix}argument {name!r} must be symmetric")
    lam = np.linalg.eigvalsh(M).min() if M.size else 0.0
    tol = 1e-10 * max(1.0, np.abs(M).max(initial=0.0))
    if (definite and lam <= tol) or lam < -tol:
        kind = "positive definite" if definite else "positive semidefinite"
        raise ValueError(f"{prefix}argument {name!r} must be {kind}, "
                         f"smallest eigenvalue {lam:.3g}")
