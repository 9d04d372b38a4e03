#!/usr/bin/env python3
"""List the import cycles of the ``lfkernels`` package; exit 1 when there is any.

The graph has one node per module of ``lfkernels/`` and one edge per ``import`` / ``from ... import``
anywhere in a module: at module level and inside functions alike (a lazy import is still a
dependency: the interface module that imports an implementation on demand still names it).
Relative imports are resolved; ``from pkg import name`` is an edge to the submodule ``pkg.name``
where there is one, else to ``pkg``. Importing ``a.b.c`` also runs the ``__init__`` of ``a`` and
``a.b``; those implicit parent edges are not counted (every submodule would then cycle with its
package), only the module named.

A cycle is a strongly connected component of more than one module; each is printed with the edges
that form it (``file:line``). Usage: ``python tools/import_cycles.py [package_dir]``.
"""

from __future__ import annotations

import ast
import sys
from collections import defaultdict
from pathlib import Path
from typing import Dict, List, Set, Tuple

Edge = Tuple[str, str, str, int]   # (importer, imported, file, line)


def modules(root: Path) -> Dict[str, Path]:
    """Every module of the package at ``root``, by dotted name (a package by its ``__init__``)."""
    out = {}
    for path in sorted(root.rglob("*.py")):
        parts = list(path.relative_to(root.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts.pop()
        out[".".join(parts)] = path
    return out


def edges(root: Path) -> Tuple[Dict[str, Path], List[Edge]]:
    mods = modules(root)
    found: List[Edge] = []
    for name, path in mods.items():
        is_pkg = path.name == "__init__.py"
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        rel = path.relative_to(root.parent).as_posix()
        for node in ast.walk(tree):
            targets: List[str] = []
            if isinstance(node, ast.Import):
                for alias in node.names:
                    # the longest prefix that is a module of the package
                    parts = alias.name.split(".")
                    for k in range(len(parts), 0, -1):
                        cand = ".".join(parts[:k])
                        if cand in mods:
                            targets.append(cand)
                            break
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    pkg = name.split(".") if is_pkg else name.split(".")[:-1]
                    if node.level > 1:
                        pkg = pkg[: len(pkg) - (node.level - 1)]
                    base = ".".join(pkg + ([node.module] if node.module else []))
                else:
                    base = node.module or ""
                for alias in node.names:
                    sub = f"{base}.{alias.name}"
                    if alias.name != "*" and sub in mods:
                        targets.append(sub)
                    elif base in mods:
                        targets.append(base)
            for t in targets:
                if t != name:
                    found.append((name, t, rel, node.lineno))
    return mods, sorted(set(found))


def strongly_connected(nodes, succ) -> List[List[str]]:
    """Tarjan's algorithm (iterative): the strongly connected components."""
    index: Dict[str, int] = {}
    low: Dict[str, int] = {}
    on: Set[str] = set()
    stack: List[str] = []
    comps: List[List[str]] = []
    counter = 0
    for start in nodes:
        if start in index:
            continue
        work = [(start, iter(sorted(succ[start])))]
        index[start] = low[start] = counter
        counter += 1
        stack.append(start)
        on.add(start)
        while work:
            v, it = work[-1]
            for w in it:
                if w not in index:
                    index[w] = low[w] = counter
                    counter += 1
                    stack.append(w)
                    on.add(w)
                    work.append((w, iter(sorted(succ[w]))))
                    break
                if w in on:
                    low[v] = min(low[v], index[w])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[v])
                if low[v] == index[v]:
                    comp = []
                    while True:
                        w = stack.pop()
                        on.discard(w)
                        comp.append(w)
                        if w == v:
                            break
                    comps.append(sorted(comp))
    return comps


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    root = Path(argv[0]) if argv else Path(__file__).resolve().parent.parent / "lfkernels"
    mods, found = edges(root.resolve())
    succ = defaultdict(set)
    for a, b, _, _ in found:
        succ[a].add(b)
    cycles = [c for c in strongly_connected(sorted(mods), succ) if len(c) > 1]
    n_edges = len({(a, b) for a, b, _, _ in found})
    if not cycles:
        print(f"import cycles: none ({len(mods)} modules, {n_edges} import edges)")
        return 0
    print(f"import cycles: {len(cycles)} ({len(mods)} modules, {n_edges} import edges)")
    for k, comp in enumerate(sorted(cycles, key=lambda c: (-len(c), c)), 1):
        inside = set(comp)
        print(f"\ncycle {k}: {len(comp)} modules: {', '.join(comp)}")
        for a, b, rel, line in sorted(e for e in found if e[0] in inside and e[1] in inside):
            print(f"  {a} -> {b}    {rel}:{line}")
    return 1


if __name__ == "__main__":
    sys.exit(main())
