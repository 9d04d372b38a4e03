"""The evaluation, benchmark and golden-vector commands of :mod:`lfkernels.cli`: ``eval`` (parsed here), and
``bench`` and ``golden``, which have their own parsers (:mod:`lfkernels.bench`, :mod:`lfkernels.golden`):
:func:`own_parser` hands them their arguments."""

from __future__ import annotations

from ._args import check_out_dir
from ._common import _backend_choices, _get_backend

#: Commands with their own parsers: ``lfkernels CMD ARGS`` runs :func:`own_parser` (CMD)(ARGS).
OWN_PARSERS = ("bench", "golden")


def cmd_eval(args) -> int:
    import time

    from .. import eval as ev

    out = check_out_dir(args.out, create=True)
    be = _get_backend(args.backend)  # a bad name fails here, before any experiment runs
    t0 = time.perf_counter()
    if args.name == "all":
        reports = ev.run_all(out, quick=args.quick, backend=be,
                             progress=lambda name: print(f"[{time.perf_counter() - t0:7.1f} s] {name}", flush=True))
    else:
        reports = [ev.run(args.name, out, quick=args.quick, backend=be)]
    for r in reports:
        print(f"\n## {r.title}\n\n{r.markdown.strip()}")
    print(f"\nreports written to {out} ({time.perf_counter() - t0:.1f} s, backend {be.name})")
    return 0


def own_parser(command: str):
    """The ``main(argv)`` of a command of :data:`OWN_PARSERS` (imported only when it runs)."""
    if command == "bench":
        # The harness has its own parser (shared with python -m perf): hand it every argument.
        from ..bench import main as bench_main

        return bench_main
    if command == "golden":
        from ..golden import main as golden_main

        return golden_main
    raise ValueError(f"command: {command!r} has no parser of its own; expected one of {OWN_PARSERS}")


def add_parsers(sub) -> None:
    """The ``eval`` subcommand, and ``bench`` and ``golden`` listed for ``--help``, on the subparsers ``sub`` of
    :func:`lfkernels.cli.build_parser`."""
    from ..eval import EXPERIMENTS

    e = sub.add_parser("eval", help="the evaluation suite: the paper's experiments (eval all | eval NAME)",
                       description="Run an experiment of the evaluation suite (or all of them), writing a markdown "
                       "report, its numbers (JSON) and PNG plots into --out; 'all' adds an index README.md. "
                       "Experiments: " + ", ".join(EXPERIMENTS) + ".")
    e.add_argument("name", choices=["all", *EXPERIMENTS], metavar="NAME",
                   help="all, or one of: " + ", ".join(EXPERIMENTS))
    e.add_argument("--out", default="lfkernels-eval", help="output folder (default: ./lfkernels-eval)")
    e.add_argument("--quick", action="store_true", help="small scenes and few samples: seconds (the CI mode)")
    e.add_argument("--backend", default="auto", help=f"stage backend: {', '.join(_backend_choices())}; default auto")
    e.set_defaults(func=cmd_eval)

    # Listed for --help; main() hands "bench ..." / "golden ..." to their own parsers before this one runs.
    sub.add_parser("bench", help="benchmark every stage and backend (the perf/ harness; bench --help)")
    sub.add_parser("golden", help="golden vectors of every stage for a port, and --check of a backend against "
                   "them (golden --help)")
