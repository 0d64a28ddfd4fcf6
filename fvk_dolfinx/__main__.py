"""Command line: ``python3 -m fvk_dolfinx run CASE.toml`` (or the ``fvk_dolfinx`` script).

Commands:
    run CASE.toml [CASE.toml ...]   check every file, then run each (see fvk_dolfinx.cases)
    check CASE.toml [...]           check the files only (no meshing)

Options of ``run``: ``--output DIR`` (default ``output/NAME``; with several cases
``DIR/NAME``), ``--quiet``, ``--h H`` (override the mesh size, e.g. for a quick look),
``--no-pictures``, ``--no-fields``. Exit status 0 on success, 2 for a bad case file or
command line, 1 when a run fails. Works under ``mpirun``: every rank runs, rank 0 prints.
"""

from __future__ import annotations

import argparse
import pathlib
import sys

from mpi4py import MPI


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="fvk_dolfinx", description="Föppl–von Kármán plates with "
                                "defects: run case files.")
    sub = p.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="check and run case files")
    run.add_argument("cases", nargs="+", type=pathlib.Path, help="TOML case files")
    run.add_argument("--output", "-o", type=pathlib.Path, default=None,
                     help="output folder (default output/NAME)")
    run.add_argument("--quiet", "-q", action="store_true", help="no progress lines")
    run.add_argument("--h", type=float, default=None, help="override the mesh size")
    run.add_argument("--no-pictures", action="store_true", help="no PNG pictures")
    run.add_argument("--no-fields", action="store_true", help="no VTX/XDMF field files")
    check = sub.add_parser("check", help="check case files without running them")
    check.add_argument("cases", nargs="+", type=pathlib.Path, help="TOML case files")
    return p


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the exit status."""
    from fvk_dolfinx.cases import CaseError, load_case, run_case

    comm = MPI.COMM_WORLD
    say = print if comm.rank == 0 else (lambda *a, **k: None)
    try:
        args = _parser().parse_args(argv)
    except SystemExit as e:  # argparse already printed the usage (on every rank)
        return int(e.code or 0)

    cases, problems = [], []
    for path in args.cases:
        try:
            cases.append(load_case(path))
        except CaseError as e:
            problems.append(str(e))
    if args.command == "run" and args.h is not None and not args.h > 0:
        problems.append(f"--h {args.h!r} is not allowed; the mesh size must be > 0")
    if problems:
        for p in problems:
            say(p, file=sys.stderr)
        return 2
    if args.command == "check":
        for c in cases:
            say(f"{c.source}: ok ({c.name}: {c.geometry['builder']}, {len(c.defects)} defect(s))")
        return 0

    status = 0
    for case in cases:
        out = args.output
        if out is not None and len(cases) > 1:
            out = out / case.name
        try:
            summary = run_case(case, comm, output=out, quiet=args.quiet, h=args.h,
                               pictures=False if args.no_pictures else None,
                               fields=False if args.no_fields else None)
        except CaseError as e:
            say(str(e), file=sys.stderr)
            status = 2
            continue
        except NotImplementedError as e:
            say(f"{case.source}: not yet: {e}", file=sys.stderr)
            status = 2
            continue
        if args.quiet:
            say(f"{case.name}: max|w| = {summary['max_abs_w']:.5g}, unstable directions "
                f"{summary['stability']}, {summary['wall_time']['total']:.1f} s")
    return status


if __name__ == "__main__":
    sys.exit(main())
