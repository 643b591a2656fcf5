"""Import JAX with 64-bit floats, once, for every module of cnpc that uses it.

The identifier, the predictive optimiser and the plant integrate small
differences of poses over many samples; single precision loses them, so cnpc
runs JAX in double precision (DESIGN.md, *Dependencies*).  Modules import
``jax`` and ``jnp`` from here instead of from JAX directly.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

jax.config.update("jax_enable_x64", True)

__all__ = ["jax", "jnp"]
