"""``lfkernels golden``: write golden vectors (``--out DIR``) or check a backend against them (``--check DIR``)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import List, Optional

from .. import _options as _opt
from ..synth import SCENES
from ._compare import _check_golden
from ._fixed import _fixed_backend
from ._results import format_results
from ._writer import write_golden

__all__ = ["main"]


def _finite(text: str) -> float:
    try:
        return _opt.real("x", float(text))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}") from None


def _parser() -> argparse.ArgumentParser:
    from ..cli._args import ArgumentParser
    from ..cli._args import count as _count

    p = ArgumentParser(
        prog="lfkernels golden",
        description="Write golden vectors of every stage (--out DIR), or check a backend against them (--check DIR).")
    mode = p.add_mutually_exclusive_group(required=True)
    mode.add_argument("--out", metavar="DIR", help="write the golden vectors and manifest.json into DIR")
    mode.add_argument("--check", metavar="DIR", help="re-run --backend on DIR's inputs and compare every stage")
    mode.add_argument("--port-check", metavar="DIR", help="build the C reference kernels/c/ with the system C compiler "
                      "and compare its words with DIR (written with --fixed) stage by stage, bit for bit")
    p.add_argument("--backend", metavar="B", help="with --check: numpy, opencl[:device], warp-cpu, warp-cuda[:N], "
                   "fixed (default for a directory written with --fixed)")
    p.add_argument("--fixed", nargs="?", const="", metavar="SPEC",
                   help="with --out: also write the bit-exact integer words of the fixed-point model; SPEC as in "
                        "backend='fixed:SPEC' (e.g. 10, 10,48, 10,acc_bits=40; default: the fixed defaults)")
    p.add_argument("--input-range", nargs=2, type=_finite, metavar=("LO", "HI"),
                   help="with --fixed: the range the input codes span (default: min/max of the frame pair)")
    p.add_argument("--scene", default="moving-object", choices=SCENES, help="built-in scene (default moving-object)")
    p.add_argument("--size", nargs=2, type=_count(1), metavar=("V", "U"), default=(32, 32),
                   help="pixels (default 32 32)")
    p.add_argument("--views", nargs=2, type=_count(1), metavar=("T", "S"), default=(9, 9), help="views (default 9 9)")
    p.add_argument("--channels", type=int, default=1, choices=(1, 3), help="colour channels (default 1)")
    p.add_argument("--seed", type=_count(0), default=0, help="texture seed (default 0)")
    return p


def _has_fixed(directory) -> bool:
    """Whether ``directory``'s manifest holds bit-exact vectors of the fixed model (False if unreadable)."""
    try:
        return "fixed" in json.loads((Path(directory) / "manifest.json").read_text())
    except (OSError, ValueError):
        return False


def main(argv: Optional[List[str]] = None) -> int:
    """``golden --out DIR [--fixed [SPEC]] [...]`` → 0; ``golden --port-check DIR`` → the C reference's exit code
    (0 every stage matches, 1 a word differs, 2 refused); ``golden --check DIR [--backend B]`` → 0 all pass,
    1 a stage failed (or a file was altered); 2 a usage error (unknown backend, not a golden directory,
    bad sizes, a fixed SPEC other than the stored one). ``--backend`` defaults to ``fixed`` for a
    directory written with ``--fixed``."""
    p = _parser()
    args = p.parse_args(argv)
    try:
        if args.out is not None:
            if args.backend is not None:
                p.error("--backend goes with --check (the golden vectors come from the float64 reference)")
            if args.input_range is not None and args.fixed is None:
                p.error("--input-range goes with --fixed")
            T, S = args.views
            V, U = args.size
            from ..cli._args import check_out_dir

            check_out_dir(args.out)
            fixed = None if args.fixed is None else _fixed_backend(args.fixed, args.input_range)
            try:
                m = write_golden(args.out, scene=args.scene, shape=(T, S, V, U), channels=args.channels,
                                 seed=args.seed, fixed=fixed)
            except OSError as exc:
                raise ValueError(f"--out: cannot write {args.out}: {exc.strerror or exc}") from None
            except ValueError as exc:
                msg = str(exc)
                if msg.startswith(("shape", "scene ")) or "filter support" in msg:   # the size: --views, --size
                    raise ValueError(f"--views {T} {S} --size {V} {U}: {msg}") from None
                raise
            total = sum(e["nbytes"] for e in m["entries"])
            extra = f", {m['fixed']['integer_entries']} of them bit-exact integer words of {m['fixed']['spec']}" \
                if "fixed" in m else ""
            print(f"wrote {len(m['entries'])} arrays{extra} ({total / 2**20:.1f} MiB of .bin, each also as .npy) and "
                  f"manifest.json to {args.out}")
            return 0
        if args.fixed is not None or args.input_range is not None:
            p.error("--fixed and --input-range go with --out (--check reads the configuration from the manifest)")
        if args.port_check is not None:
            from ._port import port_check

            if args.backend is not None:
                p.error("--backend goes with --check (--port-check runs the C reference)")
            return port_check(args.port_check).returncode
        if args.backend is None:
            if not _has_fixed(args.check):
                p.error("--check needs --backend B")
            args.backend = "fixed"
        results = _check_golden(args.check, args.backend)
    except (ValueError, TypeError, OSError, RuntimeError) as exc:
        from ..cli._args import report_error

        return report_error("golden", exc)
    print(format_results(results, f"golden check of {args.check} on backend {args.backend}"))
    if any(r.stage == "integrity" and r.status == "FAIL" for r in results):
        print("golden files were altered or are missing: nothing was run (regenerate with --out)", file=sys.stderr)
    return 1 if any(r.status == "FAIL" for r in results) else 0
