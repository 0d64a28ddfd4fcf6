"""Pseudo-arclength continuation of F(u, lam) = 0, folds, bifurcations and branch switching.

Modules: :mod:`~fvk_dolfinx.continuation.problem` (the problem contract, path starts, state
files), :mod:`~fvk_dolfinx.continuation.engine` (the engine, :class:`Continuation`),
:mod:`~fvk_dolfinx.continuation.records` (settings, path points, the CSV table, checkpoints,
results, the diagram).

The engine knows nothing of plates: it asks a problem object (`ContinuationProblem`) for its
residual, Jacobian, parameter derivative, functionals and stability count, all on PETSc objects.

Method (Keller). A path point is (u, lam) with a unit tangent t = (t_u, t_lam) in the norm

    ||(x, mu)||^2 = w <x, x> + mu^2,   <x, y> = problem.inner(x, y) or x.y / N (N: global size)

so that with the default inner product the state counts as its root-mean-square value and is
weighted comparably with the parameter whatever the mesh; `w` is `Settings.state_weight`.
A step of length ds predicts (u, lam) + ds t and corrects with Newton on

    F(u, lam) = 0,   w <t_u, u - u0> + t_lam (lam - lam0) - ds = 0,

each iteration solved by block elimination: J is factored once (KSP preonly, MUMPS), then
J z1 = -F and J z2 = -dF/dlam with that factorisation, and the scalar update follows from the
constraint. The next tangent solves the same bordered system with the previous tangent as the
border row, which keeps its orientation. Steps grow after fast corrector convergence, halve on
failure or when the tangent turns by more than `Settings.max_angle`, down to `Settings.ds_min`.

Events between two consecutive points (a, b), located on the arclength s in (0, ds) of the step
from a:
- fold: t_lam changes sign; Illinois (regula falsi) on s for t_lam(s) = 0;
- bifurcation: the stability count changes (without a fold explaining a change by one);
  bisection on s, then the eigenvalue of J nearest 0 is computed there with SLEPc.
The located bifurcation state is written to a file; `Continuation.switch_branch` takes the
kernel vector of J there (SLEPc shift-and-invert at 0, MUMPS) as the new tangent (t_u, 0), which
is the pitchfork's buckled direction off a symmetric branch.

Files in `output_dir` for a path called NAME (all written by rank 0 or collectively):
- NAME.csv: one row per point, appended and flushed as the run goes;
- NAME_checkpoint.json plus NAME_state_K.dat and NAME_tangent_K.dat: the last accepted step,
  committed atomically (the json is written to a temporary name and renamed last);
- NAME_point_R.dat: the state at each located bifurcation (R is its CSV row);
- NAME.png: the bifurcation diagram, at the end of the run (also after a failure).
The checkpoint records the number of ranks, the state's global size and the problem's
`checkpoint_layout()` (a plate's: mesh fingerprint, degree, dof counts); `Continuation.resume`
refuses a mismatch at once, saying what differs. The number of ranks may differ only if the
problem's state files do not depend on the partition (a plate's do not: its states are written
by dof coordinates); others hold vectors in the problem's parallel dof order.
"""

from fvk_dolfinx.continuation.engine import Continuation
from fvk_dolfinx.continuation.problem import (
    ContinuationProblem,
    PathStart,
    read_vec_state,
    write_vec_state,
)
from fvk_dolfinx.continuation.records import (
    KINDS,
    ContinuationError,
    ContinuationResult,
    PathPoint,
    Settings,
    plot_diagram,
)

__all__ = [
    "KINDS",
    "Continuation",
    "ContinuationError",
    "ContinuationProblem",
    "ContinuationResult",
    "PathPoint",
    "PathStart",
    "Settings",
    "plot_diagram",
    "read_vec_state",
    "write_vec_state",
]
