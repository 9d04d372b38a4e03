"""``lfkernels data``: the registry of public data sets (``list``), fetching one into the cache (``fetch``) and
the folder a set is read from (``path``). The work is :mod:`lfkernels.data`; this module only parses and prints."""

from __future__ import annotations

import sys

__all__ = ["add_parsers"]


def cmd_data(args) -> int:
    from .. import data

    out = sys.stdout
    if args.action == "list":
        out.write(f"local source: {data.local_dir() or '(none)'}\ncache: {data.cache_dir()}\n")
        for ds in data.DATASETS.values():
            where = data.find(ds.name)
            state = f"at {where}" if where else ("absent: fetch NAME" if ds.url else "absent: no direct download")
            licence = ds.licence.split(" (")[0]
            out.write(f"  {ds.name:30s} {ds.kind:10s} {licence:16s} {state}\n")
            if args.verbose:
                out.write(f"      licence: {ds.licence}\n")
            if args.verbose:
                out.write(f"      {ds.title}\n      url: {ds.url or '-'}  hash: {ds.archive_hash or '-'}"
                          f"  manifest: {'yes' if ds.manifest else 'no'}\n      hashes: {ds.hash_source}\n")
        return 0
    if args.action == "path":
        out.write(f"{data.path(args.name)}\n")
        return 0
    folder = data.fetch(args.name, url=args.url, mirror=args.mirror, force=args.force,
                        log=lambda msg: out.write(msg + "\n"))
    out.write(f"{folder}\n")
    return 0


def add_parsers(sub) -> None:
    """The ``data`` subcommand, on the subparsers ``sub`` of :func:`lfkernels.cli.build_parser`."""
    d = sub.add_parser("data", help="public data sets: list, fetch NAME, path NAME",
                       description="The registry of public data sets (HCI 4D, Stanford Lytro ESLF, ICL-NUIM, TUM "
                       "RGB-D incl. the dynamic fr3/walking_* sequences) with their licences and hashes. Sets are "
                       "looked up in $LFKERNELS_DATA when set (the only place then; fetched sets go there), else in "
                       "../shared/data and then the user cache (docs/data.md).")
    a = d.add_subparsers(dest="action", metavar="ACTION", required=True)
    lst = a.add_parser("list", help="every registered set and where it is")
    lst.add_argument("-v", "--verbose", action="store_true", help="also title, URL, hashes and how they were obtained")
    p = a.add_parser("path", help="print the folder of a set (exit 2 with the fetch command when absent)")
    p.add_argument("name", metavar="NAME")
    f = a.add_parser("fetch", help="download a set into the cache and verify what the registry knows of it")
    f.add_argument("name", metavar="NAME")
    src = f.add_mutually_exclusive_group()
    src.add_argument("--url", default=None, metavar="URL", help="the archive from here instead of the official URL")
    src.add_argument("--from", dest="mirror", default=None, metavar="BASE",
                     help="a server holding a data folder of the shared layout: files from BASE/FOLDER/FILE, each "
                     "checked against the registry's sha256")
    f.add_argument("--force", action="store_true", help="fetch even if a complete copy is present")
    d.set_defaults(func=cmd_data)
