"""Classical fourth-order Runge-Kutta, the one integrator every built-in task uses."""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp

Array = jax.Array

__all__ = ["rk4"]


def rk4(derivative: Callable[[Array], Array], state: Array, period: float, substeps: int) -> Array:
    """``substeps`` steps of classical RK4 over one control period of length ``period`` of
    ds/dt = derivative(s); the caller's ``derivative`` holds the action constant. The loop is
    static and small, so it is unrolled on purpose. Shape (..., S) -> (..., S)."""
    state = jnp.asarray(state)
    h = period / substeps
    for _ in range(substeps):
        k1 = derivative(state)
        k2 = derivative(state + 0.5 * h * k1)
        k3 = derivative(state + 0.5 * h * k2)
        k4 = derivative(state + h * k3)
        state = state + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return state
