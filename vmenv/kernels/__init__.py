"""Layer 1: numba kernels (arrays in, arrays out)."""
