"""Command line: ``python3 -m fvk_dolfinx run CASE.toml`` (or the ``fvk_dolfinx`` script).

Commands:
    run CASE.toml [CASE.toml ...]   check every file and output folder, then run each case
    check CASE.toml [...]           check the files only (no meshing); prints the cell estimate
    resume CASE.toml                continue a [continuation] or [dynamics] case from its
                                    checkpoint in the output folder (to the case file's
                                    target / t_end and max_steps as they are now)

Options of ``run``: ``--output DIR`` (default ``output/NAME``; with several cases
``DIR/NAME``), ``--overwrite`` (replace an earlier run there), ``--quiet``, ``--h H`` (override
the mesh size; not for a mesh file), ``--max-cells N`` (raise the limit of the estimated cell
count), ``--no-pictures``, ``--no-fields``. ``resume`` takes the same options but
``--overwrite`` (give the ``--h`` of the run it continues). Works under ``mpirun``: every rank
runs, rank 0 prints.

Exit status (see EXIT_CODES): 0 a stable state was written; 2 a bad case file or command line
(nothing run); 3 a result was written but it is not stable (``"stable": false`` in the JSON; the
message says what to try); 4 Newton failed, no result (the message says why and what to try);
5 the output folder cannot be used (not writable, under a file, holding an earlier run without
``--overwrite``, nothing to resume), found before meshing; 1 any other failure (a traceback).
With several cases, the largest status of them.
"""

from __future__ import annotations

import argparse
import pathlib
import sys

from mpi4py import MPI

from fvk_dolfinx.cases import Case, CaseError, SolveError, load_case, run_case
from fvk_dolfinx.io import OutputFolderError, check_output_folder
from fvk_dolfinx.utils import rank0_print

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_BAD_INPUT = 2
EXIT_UNSTABLE = 3
EXIT_NEWTON = 4
EXIT_OUTPUT = 5
EXIT_CODES = {
    EXIT_OK: "a stable state was found and written",
    EXIT_FAILED: "any other failure (with a traceback)",
    EXIT_BAD_INPUT: "a bad case file or command line: nothing was run",
    EXIT_UNSTABLE: "the state written is not stable (\"stable\": false in the JSON); the "
                   "message says what to try",
    EXIT_NEWTON: "Newton failed, no result written; the message says why and what to try",
    EXIT_OUTPUT: "the output folder cannot be used (not writable, under a file, holding an "
                 "earlier run without --overwrite, nothing to resume); found before meshing",
}


def _epilog() -> str:
    return "exit status:\n" + "\n".join(f"  {k}  {v}" for k, v in EXIT_CODES.items())


def _add_run_options(p: argparse.ArgumentParser, overwrite: bool) -> None:
    p.add_argument("--output", "-o", type=pathlib.Path, default=None,
                   help="output folder (default output/NAME; with several cases DIR/NAME)")
    if overwrite:
        p.add_argument("--overwrite", action="store_true",
                       help="replace an earlier run in the output folder (its files, listed in "
                       "its JSON, are removed first; other files are kept)")
    p.add_argument("--quiet", "-q", action="store_true", help="no progress lines")
    p.add_argument("--h", type=float, default=None,
                   help="override the mesh size (not for a mesh file)")
    p.add_argument("--max-cells", type=int, default=None,
                   help="limit of the estimated cell count (default [geometry] max_cells, "
                   "2000000)")
    p.add_argument("--no-pictures", action="store_true", help="no PNG pictures")
    p.add_argument("--no-fields", action="store_true", help="no VTX/XDMF field files")


def _parser() -> argparse.ArgumentParser:
    fmt = argparse.RawDescriptionHelpFormatter
    p = argparse.ArgumentParser(prog="fvk_dolfinx", description="Föppl–von Kármán plates with "
                                "defects: run case files.", epilog=_epilog(), formatter_class=fmt)
    sub = p.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="check and run case files", epilog=_epilog(),
                         formatter_class=fmt)
    run.add_argument("cases", nargs="+", type=pathlib.Path, help="TOML case files")
    _add_run_options(run, overwrite=True)
    resume = sub.add_parser("resume", help="continue a [continuation] or [dynamics] case from "
                            "its checkpoint in the output folder", epilog=_epilog(),
                            formatter_class=fmt)
    resume.add_argument("cases", nargs=1, type=pathlib.Path, help="the TOML case file")
    _add_run_options(resume, overwrite=False)
    check = sub.add_parser("check", help="check case files without running them",
                           epilog=_epilog(), formatter_class=fmt)
    check.add_argument("cases", nargs="+", type=pathlib.Path, help="TOML case files")
    check.add_argument("--h", type=float, default=None, help="check with this mesh size")
    check.add_argument("--max-cells", type=int, default=None,
                       help="limit of the estimated cell count")
    return p


def _load(args, say) -> list | None:
    """The checked cases with the command line's overrides, or None (problems printed)."""
    cases, problems = [], []
    if args.h is not None and not args.h > 0:
        problems.append(f"--h {args.h!r} is not allowed; the mesh size must be > 0")
    if args.max_cells is not None and args.max_cells < 1:
        problems.append(f"--max-cells {args.max_cells!r} is not allowed; it must be >= 1")
    for path in args.cases:
        try:
            case = load_case(path)
            if args.max_cells is not None and not problems:
                case = case.with_max_cells(args.max_cells)
            if args.h is not None and not problems:
                case = case.with_h(args.h)
            cases.append(case)
        except CaseError as e:
            problems.append(str(e).replace("a mesh size does not apply", "--h does not apply"))
    if problems:
        for p in problems:
            say(p, file=sys.stderr)
        return None
    return cases


def _run_one(case: Case, out: pathlib.Path, args, comm: MPI.Comm, say) -> int:
    """Run one case; its exit status (the problem printed)."""
    overwrite = getattr(args, "overwrite", False)
    try:
        summary = run_case(case, comm, output=out, quiet=args.quiet, overwrite=overwrite,
                           resume=args.command == "resume",
                           pictures=False if args.no_pictures else None,
                           fields=False if args.no_fields else None)
    except CaseError as e:
        problem, status = str(e), EXIT_BAD_INPUT
    except NotImplementedError as e:
        problem, status = f"{case.source}: not yet: {e}", EXIT_BAD_INPUT
    except OutputFolderError as e:
        problem, status = f"{case.source}: {e}", EXIT_OUTPUT
    except SolveError as e:
        problem, status = f"{case.source}: no result: {e.reason}\n{e.advice}", EXIT_NEWTON
    else:
        return _verdict(case, summary, args.quiet, say)
    say(problem, file=sys.stderr)
    return status


def _verdict(case: Case, summary: dict, quiet: bool, say) -> int:
    """The exit status of a run that wrote a result (warnings printed)."""
    if quiet:
        say(f"{case.name}: max|w| = {summary['max_abs_w']:.5g}, unstable directions "
            f"{summary['stability']}, {summary['wall_time']['total']:.1f} s")
    status = EXIT_OK
    if not summary["stable"]:
        say(f"{case.source}: {summary['advice']}", file=sys.stderr)
        status = EXIT_UNSTABLE
    if not summary["shallow"]:
        say(f"{case.source}: warning: max|w| = {summary['max_abs_w']:.4g} exceeds "
            f"0.3 x the plate's diameter ({summary['diameter']:.4g}); the shallow-shell "
            "(FvK) equations are not meant for it", file=sys.stderr)
    return status


def _outputs(cases: list[Case], output: pathlib.Path | None) -> list[pathlib.Path]:
    """Each case's output folder: ``output`` (``output/NAME`` with several cases), default
    ``output/NAME``."""
    if output is None:
        return [pathlib.Path("output") / c.name for c in cases]
    return [output / c.name if len(cases) > 1 else output for c in cases]


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the exit status (see ``EXIT_CODES``)."""
    comm = MPI.COMM_WORLD
    say = rank0_print(comm)
    try:
        args = _parser().parse_args(argv)
    except SystemExit as e:  # argparse already printed the usage (on every rank)
        return int(e.code or 0)

    cases = _load(args, say)
    if cases is None:
        return EXIT_BAD_INPUT
    if args.command == "check":
        for c in cases:
            n = c.cells_estimate
            say(f"{c.source}: ok ({c.name}: {c.geometry['builder']}, {len(c.defects)} "
                f"defect(s)" + (f", ~{n:.0f} cells" if n else "") + ")")
        return EXIT_OK
    outputs = _outputs(cases, args.output)
    # every output folder checked before the first case is meshed
    for case, out in zip(cases, outputs):
        try:
            check_output_folder(comm, out, case.name, overwrite=getattr(args, "overwrite", False)
                                or args.command == "resume")
        except OutputFolderError as e:
            say(f"{case.source}: {e}", file=sys.stderr)
            return EXIT_OUTPUT
    return max(_run_one(case, out, args, comm, say) for case, out in zip(cases, outputs))


if __name__ == "__main__":
    sys.exit(main())
