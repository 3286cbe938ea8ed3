"""LAIfO in JAX."""
