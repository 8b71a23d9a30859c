"""The library's shape, counted from its source with `ast` (no import): what makes a change touch many files.

    python benchmarks/structure_metrics.py [--list]

Counts, over ``bkediff_minimal/``:

* late imports: imports of the package's own modules inside a function body (with ``--list``: where);
* import cycles among modules and among packages, over every import (top-level and late), as strongly connected
  components of more than one node;
* arm names (``white-mse``, ``colored-cm``, ``colored-mixed0.5`` ...) spelled as string literals: in how many files;
* noise factories: functions outside ``noise.py`` that build a noise law (call ``ColoredNoise`` / ``WhiteNoise``);
* modules over 400 lines;
* infrastructure share: lines of provenance, canaries, records, execution, the browser harness and command-line
  checks (`INFRASTRUCTURE`) over all lines; lines per package.
"""
from __future__ import annotations

import argparse
import ast
import re
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "bkediff_minimal"
ARM_RE = re.compile(r"^(white|colored)-(mse|cm|mixed)([0-9]*\.?[0-9]+)?(-xi)?$")
# modules (relative to the package) that keep results current and reachable rather than compute them
INFRASTRUCTURE = ("experiments/", "web/", "claims/records.py", "claims/registry.py", "cli.py", "paths.py", "errors.py",
                  "report.py", "pusht/cli.py", "pusht/cli_checks.py", "pusht/policy_cli.py", "pusht/study_cli.py",
                  "pusht/analysis_cli.py", "pusht/canaries.py", "pusht/study_record.py", "pusht/study_results.py",
                  "conwip/cli.py", "conwip/canaries.py", "hj/cli.py")


def modules() -> dict[str, Path]:
    out = {}
    for f in sorted(PKG.rglob("*.py")):
        rel = f.relative_to(ROOT).with_suffix("")
        parts = list(rel.parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = f
    return out


def _resolve(mod: str, node: ast.ImportFrom | ast.Import, is_pkg: bool) -> list[str]:
    if isinstance(node, ast.Import):
        return [a.name for a in node.names if a.name.startswith("bkediff_minimal")]
    if node.level == 0:
        base = node.module or ""
        if not base.startswith("bkediff_minimal"):
            return []
    else:
        parts = mod.split(".")
        anchor = parts if is_pkg else parts[:-1]
        anchor = anchor[: len(anchor) - (node.level - 1)]
        base = ".".join(anchor + ([node.module] if node.module else []))
    return [base] + [f"{base}.{a.name}" for a in node.names]


def import_graph(mods: dict[str, Path]):
    """(edges module -> imported module, late imports [(module, line, target)])."""
    edges, late = defaultdict(set), []
    for mod, f in mods.items():
        tree = ast.parse(f.read_text())
        is_pkg = f.name == "__init__.py"
        funcs = [n for n in ast.walk(tree) if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef))]
        inside = {id(n) for fn in funcs for n in ast.walk(fn) if isinstance(n, (ast.Import, ast.ImportFrom))}
        for node in ast.walk(tree):
            if not isinstance(node, (ast.Import, ast.ImportFrom)):
                continue
            targets = [t for t in _resolve(mod, node, is_pkg) if t in mods]
            if isinstance(node, ast.ImportFrom) and node.module is None and not targets:
                continue
            for t in targets:
                if t != mod:
                    edges[mod].add(t)
            if id(node) in inside and targets:
                late.append((mod, node.lineno, targets[0]))
    return edges, late


def cycles(edges: dict[str, set]) -> list[list[str]]:
    """Strongly connected components with more than one node (Tarjan)."""
    index, low, stack, on, out, counter = {}, {}, [], set(), [], [0]
    nodes = set(edges) | {t for ts in edges.values() for t in ts}

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in edges.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    import sys

    sys.setrecursionlimit(10_000)
    for v in sorted(nodes):
        if v not in index:
            visit(v)
    return out


def package_of(mod: str) -> str:
    parts = mod.split(".")
    return ".".join(parts[:2]) if len(parts) > 1 else parts[0]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--list", action="store_true", help="list the late imports and the files that spell arm names")
    a = ap.parse_args()
    mods = modules()
    edges, late = import_graph(mods)
    # a package's __init__ re-exporting its modules is not a dependency between packages
    pkg_edges = defaultdict(set)
    for m, ts in edges.items():
        for t in ts:
            if package_of(m) != package_of(t):
                pkg_edges[package_of(m)].add(package_of(t))
    mod_cycles, pkg_cycles = cycles(edges), cycles(pkg_edges)
    arm_files, factories, lines, big = defaultdict(set), [], {}, []
    for f in mods.values():
        text = f.read_text()
        tree = ast.parse(text)
        n = len(text.splitlines())
        lines[f.relative_to(PKG).as_posix()] = n
        if n > 400:
            big.append((f.relative_to(PKG).as_posix(), n))
        for node in ast.walk(tree):
            if isinstance(node, ast.Constant) and isinstance(node.value, str) and ARM_RE.match(node.value):
                arm_files[f.relative_to(PKG).as_posix()].add(node.value)
        if f.name != "noise.py":
            for fn in (n for n in ast.walk(tree) if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef))):
                calls = {c.func.id if isinstance(c.func, ast.Name) else getattr(c.func, "attr", "")
                         for c in ast.walk(fn) if isinstance(c, ast.Call)}
                if calls & {"ColoredNoise", "WhiteNoise"}:
                    factories.append(f"{f.relative_to(PKG).as_posix()}:{fn.name}")
    total = sum(lines.values())
    infra = sum(n for p, n in lines.items() if any(p == i or (i.endswith("/") and p.startswith(i))
                                                  for i in INFRASTRUCTURE))
    per_pkg = defaultdict(int)
    for p, n in lines.items():
        per_pkg[p.split("/")[0] if "/" in p else "(top)"] += n
    print(f"late intra-package imports: {len(late)}")
    print(f"module cycles: {len(mod_cycles)}" + "".join(f"\n  {' <-> '.join(c)}" for c in mod_cycles))
    print(f"package cycles: {len(pkg_cycles)}" + "".join(f"\n  {' <-> '.join(c)}" for c in pkg_cycles))
    print(f"files spelling arm names: {len(arm_files)}")
    print(f"noise factories outside noise.py: {len(factories)} ({', '.join(factories)})")
    print(f"modules over 400 lines: {len(big)} ({', '.join(f'{p} {n}' for p, n in sorted(big))})")
    print(f"lines: {total}; infrastructure {infra} ({infra / total:.0%})")
    print("lines per package: " + ", ".join(f"{k} {v}" for k, v in sorted(per_pkg.items())))
    if a.list:
        print("\nlate imports:")
        for m, ln, t in late:
            print(f"  {m}:{ln} -> {t}")
        print("\narm names:")
        for p, names in sorted(arm_files.items()):
            print(f"  {p}: {', '.join(sorted(names))}")


if __name__ == "__main__":
    main()
