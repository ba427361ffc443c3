"""Layer 1: pure math on numpy arrays (cameras, rotations, Procrustes, triangulation, warps). No I/O, no Qt."""
