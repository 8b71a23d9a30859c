"""What a result depends on, computed from the code: import closures, source hashed by meaning, data by content.

The key of every cached or recorded result (`artifacts.cached`, `recorded.write_provenance`, `report.record`) is
built here, so that no module list is kept by hand anywhere:

* **Import closure.** Starting from the code that produces a result (modules, functions, classes, or a script's
  path), every ``import`` and ``from ... import`` of a project module is followed, module-level and function-local
  ones alike, through the package ``__init__`` files Python executes on the way (``from .a.b import f`` runs
  ``a/__init__.py`` and ``a/b.py``). The closure is read from the source with `ast`; nothing is imported.
* **Hash by meaning.** A module's hash is the SHA-256 of its normalized syntax tree: docstrings removed, then
  ``ast.dump`` without line numbers. Comments, blank lines, formatting and docstrings do not change it; any change
  to a statement, a constant, a name or a signature does.
* **Data by content.** A file shipped inside the package (the demonstration dataset, the claims list, ...) is a
  dependency of every closure module that names it in a string constant; its bytes are hashed. Files outside the
  package that a computation reads (recorded weights) are passed explicitly as ``inputs`` by the caller.

`SourceTree` works on any checkout (``SourceTree(path)``), which is how a recorded run's fingerprint is computed at
the commit that produced it. A tree keeps what it read from each file (syntax tree, meaning hash, imports, string
constants) until the file's modification time or size changes, so the second and later fingerprints in a process
cost milliseconds instead of parsing the closure again.
"""
from __future__ import annotations

import ast
import hashlib
import os
import re
import sys
import types
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable

PACKAGE = "bkediff_minimal"
_MODULE_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)*$")
_HERE = Path(__file__).resolve().parents[2]  # the folder that holds the package


def file_sha256(path: str | os.PathLike, n: int = 16) -> str:
    """SHA-256 of a file's bytes (first `n` hex digits)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()[:n]


def _strip_docstrings(tree: ast.AST) -> ast.AST:
    for node in ast.walk(tree):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
            body = node.body
            if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant) \
                    and isinstance(body[0].value.value, str):
                node.body = body[1:] or [ast.Pass()]
    return tree


def normalized_source(source: str) -> str:
    """The syntax tree of `source` without docstrings, as ``ast.dump`` text (no line numbers, no comments)."""
    return ast.dump(_strip_docstrings(ast.parse(source)), include_attributes=False)


def source_meaning_hash(source: str) -> str:
    """Hash of `normalized_source` (16 hex digits): equal for sources that differ only in docs and layout."""
    return hashlib.sha256(normalized_source(source).encode()).hexdigest()[:16]


@dataclass
class SourceTree:
    """The project's modules as files under `root` (the folder holding the ``bkediff_minimal`` package)."""

    root: Path = _HERE
    _cache: dict = field(default_factory=dict, repr=False)

    def __post_init__(self):
        self.root = Path(self.root).resolve()
        self.package_dir = self.root / PACKAGE

    # ------------------------------------------------------------------ modules and files
    def module_file(self, name: str) -> Path | None:
        """The file of project module `name` (``a.b`` -> ``a/b.py`` or ``a/b/__init__.py``), or None."""
        if not _MODULE_NAME.match(name) or (name != PACKAGE and not name.startswith(PACKAGE + ".")):
            return None  # only the package's own modules, named as Python names (a record cannot point elsewhere)
        rel = Path(*name.split("."))
        for p in (self.root / rel.with_suffix(".py"), self.root / rel / "__init__.py"):
            if p.is_file():
                return p
        return None

    def is_package(self, name: str) -> bool:
        f = self.module_file(name)
        return f is not None and f.name == "__init__.py"

    def _read(self, path: Path) -> tuple[str, ast.Module]:
        return self._of_file("src", path, lambda text: (text, ast.parse(text, filename=str(path))))

    def _of_file(self, kind: str, path: Path, compute, *extra):
        """`compute(text)` for the file at `path`, kept per process until the file changes (its modification time
        or size): a chapter or test fingerprints the same modules many times, and parsing them is most of it."""
        st = path.stat()
        key = (kind, str(path), st.st_mtime_ns, st.st_size, *extra)
        if key not in self._cache:
            self._cache[key] = compute(path.read_text() if kind == "src" else self._read(path)[0])
        return self._cache[key]

    # ------------------------------------------------------------------ imports
    def _resolve_relative(self, module: str | None, level: int, importer: str, importer_is_pkg: bool) -> str:
        if level == 0:
            return module or ""
        base = importer.split(".")
        if not importer_is_pkg:
            base = base[:-1]
        if level > 1:
            base = base[: len(base) - (level - 1)]
        return ".".join(base + ([module] if module else []))

    def _with_parents(self, name: str) -> list[str]:
        parts = name.split(".")
        return [".".join(parts[:i]) for i in range(1, len(parts) + 1)]

    def direct_imports(self, name: str | None = None, path: Path | None = None) -> set[str]:
        """Project modules imported anywhere in module `name` (or in the script at `path`), parents included."""
        path = path or self.module_file(name)
        importer = name or "__main__"
        return set(self._of_file("imports", path, lambda _: self._direct_imports(path, importer), importer))

    def _direct_imports(self, path: Path, importer: str) -> frozenset[str]:
        is_pkg = path.name == "__init__.py"
        _, tree = self._read(path)
        found: set[str] = set()
        for node in ast.walk(tree):
            targets: list[str] = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = self._resolve_relative(node.module, node.level, importer, is_pkg)
                targets = [base]
                # ``from pkg import sub``: `sub` may be a submodule rather than a name defined in pkg/__init__
                targets += [f"{base}.{a.name}" for a in node.names if self.module_file(f"{base}.{a.name}")]
            for t in targets:
                for m in self._with_parents(t):
                    if self.module_file(m) is not None:
                        found.add(m)
        found.discard(importer)
        return frozenset(found)

    def closure(self, roots: Iterable[str | Path]) -> list[str]:
        """Sorted project modules in the import closure of `roots` (module names or script paths)."""
        seen: set[str] = set()
        todo: list[str] = []
        for r in roots:
            if isinstance(r, Path):
                todo += sorted(self.direct_imports(path=r))
            else:
                todo += self._with_parents(r)
        while todo:
            m = todo.pop()
            if m in seen or self.module_file(m) is None:
                continue
            seen.add(m)
            todo += sorted(self.direct_imports(m) - seen)
        return sorted(seen)

    # ------------------------------------------------------------------ hashes
    def module_hash(self, name: str) -> str:
        return self._of_file("meaning", self.module_file(name), source_meaning_hash)

    def data_files(self, modules: Iterable[str]) -> list[Path]:
        """Package data files (not Python) named by a string constant in one of `modules`."""
        by_name: dict[str, list[Path]] = {}
        for p in self.package_dir.rglob("*"):
            if p.is_file() and p.suffix not in (".py", ".pyc") and "__pycache__" not in p.parts:
                by_name.setdefault(p.name, []).append(p)
        out: set[Path] = set()
        for m in modules:
            for name in self._of_file("strings", self.module_file(m), lambda _, m=m: self.string_constants(m)):
                out.update(by_name.get(name, ()))
        return sorted(out)

    def string_constants(self, module: str) -> frozenset[str]:
        """The string constants of `module`'s source (candidate names of data files)."""
        _, tree = self._read(self.module_file(module))
        return frozenset(node.value for node in ast.walk(tree)
                         if isinstance(node, ast.Constant) and isinstance(node.value, str))

    def fingerprint(self, roots: Iterable[str | Path], inputs: Iterable[str | os.PathLike] = ()) -> dict:
        """Per-module meaning hashes of the closure of `roots`, content hashes of its data files and `inputs`,
        and one combined ``hash`` over all of them."""
        mods = self.closure(roots)
        modules = {m: self.module_hash(m) for m in mods}
        data = {str(p.relative_to(self.root)): self.file_hash(p) for p in self.data_files(mods)}
        for p in inputs:
            p = Path(p)
            data[_display_path(p)] = self.file_hash(p) if p.exists() else "missing"
        h = hashlib.sha256()
        for k in sorted(modules):
            h.update(f"m {k} {modules[k]}\n".encode())
        for k in sorted(data):
            h.update(f"d {k} {data[k]}\n".encode())
        return {"hash": h.hexdigest()[:16], "modules": modules, "data": data}

    def rehash(self, fingerprint: dict) -> dict:
        """Today's hashes of the modules and data files a recorded `fingerprint` names ('gone' if removed)."""
        return {"modules": {m: self.module_hash(m) if self.module_file(m) else "gone"
                            for m in fingerprint.get("modules", {})},
                "data": {d: self.file_hash(self.root / d) if (self.root / d).is_file() else "gone"
                         for d in fingerprint.get("data", {})}}

    def file_hash(self, p: Path) -> str:
        st = p.stat()
        key = ("file", str(p), st.st_mtime_ns, st.st_size)
        if key not in self._cache:
            self._cache[key] = file_sha256(p)
        return self._cache[key]


def _display_path(p: Path) -> str:
    p = Path(p).resolve()
    for base in (_HERE, Path.cwd()):
        try:
            return str(p.relative_to(base))
        except ValueError:
            pass
    return p.name


_TREE = SourceTree()


def current_tree() -> SourceTree:
    """The `SourceTree` of the installed package (shared, so repeated hashing is cached)."""
    return _TREE


# ---------------------------------------------------------------------- roots from live objects
def _code_roots(code: types.CodeType, env: dict, seen: set, roots: set, extra: list) -> None:
    """Project modules referenced by a code object defined outside the package (a chapter's lambda)."""
    if id(code) in seen:
        return
    seen.add(id(code))
    extra.append(_code_digest(code))
    for name in code.co_names + code.co_freevars:
        if name in env:
            _object_roots(env[name], seen, roots, extra)
    for c in code.co_consts:
        if isinstance(c, types.CodeType):
            _code_roots(c, env, seen, roots, extra)


def _code_digest(code: types.CodeType) -> str:
    consts = [(_code_digest(c) if isinstance(c, types.CodeType) else repr(c)) for c in code.co_consts]
    return hashlib.sha256(code.co_code + repr((consts, code.co_names)).encode()).hexdigest()[:16]


def _object_roots(obj: Any, seen: set, roots: set, extra: list) -> None:
    if isinstance(obj, types.ModuleType):
        if obj.__name__.split(".")[0] == PACKAGE:
            roots.add(obj.__name__)
        return
    mod = getattr(obj, "__module__", None)
    if isinstance(mod, str) and mod.split(".")[0] == PACKAGE:
        roots.add(mod)
        return
    if isinstance(obj, (types.FunctionType, types.LambdaType)):
        env = dict(obj.__globals__)
        if obj.__closure__:
            env.update({n: c.cell_contents for n, c in zip(obj.__code__.co_freevars, obj.__closure__)
                        if _cell_filled(c)})
        _code_roots(obj.__code__, env, seen, roots, extra)
    elif isinstance(obj, types.MethodType):
        _object_roots(obj.__func__, seen, roots, extra)


def _cell_filled(cell) -> bool:
    try:
        cell.cell_contents  # noqa: B018 - reading an empty cell raises ValueError
        return True
    except ValueError:
        return False


def roots_of(*objects: Any) -> tuple[list[str | Path], list[str]]:
    """(roots, digests) of live objects: project modules, functions and classes give their module; a function
    defined outside the package (a chapter's helper or lambda) gives the project modules it references, followed
    through the helpers it calls, and a digest of its own bytecode; a string names a module; a Path is a script."""
    roots: set = set()
    paths: list[Path] = []
    extra: list[str] = []
    seen: set = set()
    for o in objects:
        if isinstance(o, str):
            roots.add(o)
        elif isinstance(o, Path):
            paths.append(o)
        elif isinstance(o, (list, tuple)):
            r, e = roots_of(*o)
            roots.update(x for x in r if isinstance(x, str))
            paths += [x for x in r if isinstance(x, Path)]
            extra += e
        else:
            _object_roots(o, seen, roots, extra)
    return sorted(roots) + paths, extra


def fingerprint_of(*objects: Any, inputs: Iterable[str | os.PathLike] = ()) -> dict:
    """`SourceTree.fingerprint` of the code behind live `objects` (see `roots_of`), with their digests."""
    roots, extra = roots_of(*objects)
    fp = current_tree().fingerprint(roots, inputs)
    if extra:
        fp["code"] = sorted(set(extra))
        fp["hash"] = hashlib.sha256((fp["hash"] + " ".join(fp["code"])).encode()).hexdigest()[:16]
    return fp


def loaded_project_modules() -> list[str]:
    """Project modules imported into this process (what a chapter's kernel has run so far)."""
    return sorted(m for m in list(sys.modules) if m.split(".")[0] == PACKAGE and current_tree().module_file(m))


def changed_modules(recorded: dict, current: dict) -> list[str]:
    """Modules and data files whose hash differs between two fingerprints (added or removed ones included)."""
    out = []
    for part in ("modules", "data"):
        a, b = recorded.get(part, {}), current.get(part, {})
        out += sorted(k for k in set(a) | set(b) if a.get(k) != b.get(k))
    return out
