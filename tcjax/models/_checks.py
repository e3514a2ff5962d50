"""Shape checks at the models' edges: one ValueError naming the argument, expected and actual."""

from __future__ import annotations

import jax
import jax.numpy as jnp


def check_float(name: str, x: jax.Array) -> None:
    """Raise ValueError unless ``x`` has a floating dtype (the models never rescale integers)."""
    if not jnp.issubdtype(x.dtype, jnp.floating):
        raise ValueError(f"{name}: expected a floating dtype, got {x.dtype}")


def check_joints(name: str, x: jax.Array, num_joints: int | None = None,
                 batch: int | None = None) -> int:
    """Check that ``x`` is a float ``(B, J, 3)`` joint array; return its J."""
    expected = (batch if batch is not None else "B",
                num_joints if num_joints is not None else "J", 3)
    if (x.ndim != 3 or x.shape[-1] != 3 or (num_joints is not None and x.shape[1] != num_joints)
            or (batch is not None and x.shape[0] != batch)):
        raise ValueError(f"{name}: expected shape {expected}, got {x.shape}")
    check_float(name, x)
    return x.shape[1]
