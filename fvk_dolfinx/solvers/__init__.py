"""Linear algebra and nonlinear solvers: PETSc KSP/SNES under a per-problem prefix."""
