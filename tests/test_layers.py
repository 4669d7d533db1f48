"""The layers of docs/architecture.md: each package imports only those below it; the model is pure."""

import ast
import re
import sys
from collections.abc import Collection
from pathlib import Path

import pytest

from conftest import ROOT

SRC = ROOT / "src" / "vmcbraid"
# lowest first; a module may import its own layer and any lower one
LAYERS = [
    "model",
    "clock",
    "files",
    "telemetry",
    "hardware",
    "node",
    "twin",
    "views",
    "station",
    "evolve",
    "calibrate",
    "api",
    "cli",
]
PURE_ALLOWED = {
    "__future__",
    "collections",
    "dataclasses",
    "hashlib",
    "importlib",  # the package's lazy names (model/__init__) load its own modules by name
    "ipaddress",
    "json",
    "math",
    "re",
    "tomllib",
    "typing",
    "numpy",
}


def _imports(path: Path, src: Path = SRC) -> list[tuple[str, int]]:
    """Absolute names of everything ``path`` imports (relative imports resolved)."""
    tree = ast.parse(path.read_text(), str(path))
    rel = path.relative_to(src.parent).parts
    pkg = rel[:-1]
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(a.name, node.lineno) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = list(pkg[: len(pkg) - node.level + 1])
                name = ".".join(base + ([node.module] if node.module else []))
            else:
                name = node.module or ""
            if name == "vmcbraid":  # `from .. import station`: the names are the package's modules
                out += [(f"vmcbraid.{a.name}", node.lineno) for a in node.names]
            else:
                out.append((name, node.lineno))
    return out


def _layer(parts: tuple[str, ...]) -> str | None:
    if len(parts) < 2:
        return None
    name = parts[1].removesuffix(".py")
    return name if name in LAYERS else None


def layer_violations(path: Path, src: Path = SRC) -> list[str]:
    own = _layer(path.relative_to(src.parent).parts)
    if own is None:
        return []
    bad = []
    for name, line in _imports(path, src):
        parts = tuple(name.split("."))
        other = _layer(parts) if parts[0] == "vmcbraid" else None
        if other is not None and LAYERS.index(other) > LAYERS.index(own):
            bad.append(
                f"{path.relative_to(src)}:{line}: layer '{own}' imports '{name}' from the higher layer '{other}'"
            )
    return bad


_IMPURE = re.compile(r"(?<![\w.])(open\(|time\.|random\.|print\(|datetime\.)")


def purity_violations(path: Path, src: Path = SRC) -> list[str]:
    bad = []
    for name, line in _imports(path, src):
        top = name.split(".")[0]
        if (top == "vmcbraid" and not name.startswith("vmcbraid.model")) or (
            top != "vmcbraid" and top not in PURE_ALLOWED
        ):
            bad.append(f"{path.name}:{line}: the pure model imports {name}")
    for i, text in enumerate(path.read_text().splitlines(), 1):
        code = text.split("#", 1)[0]
        if _IMPURE.search(code):
            bad.append(
                f"{path.name}:{i}: the pure model does I/O, reads a clock or uses global randomness: {text.strip()}"
            )
    return bad


FILES = sorted(SRC.rglob("*.py"))


@pytest.mark.parametrize("path", FILES, ids=lambda p: str(p.relative_to(SRC)))
def test_imports_go_only_downwards(path):
    assert layer_violations(path) == []


@pytest.mark.parametrize("path", sorted((SRC / "model").rglob("*.py")), ids=lambda p: p.name)
def test_model_is_pure(path):
    assert purity_violations(path) == []


def _api_names() -> set[str]:
    import vmcbraid

    return {n for n in vmcbraid.__all__ if n != "__version__"}


def api_importers(src: Path = SRC, api_names: set[str] | None = None) -> list[str]:
    """Files of the package that import ``vmcbraid.api``, or one of the names ``vmcbraid``
    re-exports from it (``from vmcbraid import solve``): the API is a door for users, and the
    code behind it never goes through it (``vmcbraid/__init__`` loads it by name, lazily)."""
    names = _api_names() if api_names is None else api_names
    bad = []
    for path in sorted(src.rglob("*.py")):
        for name, line in _imports(path, src):
            top = name.split(".")
            if top[:2] == ["vmcbraid", "api"] or (len(top) == 2 and top[0] == "vmcbraid" and top[1] in names):
                bad.append(f"{path.relative_to(src)}:{line}: imports {name}")
    return bad


def test_nothing_in_the_package_imports_the_api():
    assert (SRC / "api.py").is_file()
    assert api_importers() == []


def test_the_checkers_catch_violations(tmp_path):
    src = tmp_path / "vmcbraid"
    (src / "model").mkdir(parents=True)
    (src / "node").mkdir()
    up = src / "model" / "bad.py"
    up.write_text("from ..station import view\nimport zmq\nwith open('x') as f: pass\n")
    ok = src / "node" / "fine.py"
    ok.write_text("from ..model import vmc\nfrom vmcbraid.telemetry import schema\n")
    assert layer_violations(up, src) == [
        "model/bad.py:1: layer 'model' imports 'vmcbraid.station' from the higher layer 'station'"
    ]
    assert len(purity_violations(up, src)) == 3
    assert layer_violations(ok, src) == []
    # the API sits just below the command line: it may use every layer under it, and nothing
    # under it may use the API (nor, below the CLI, may the API be skipped by the CLI's layer)
    api = src / "api.py"
    api.write_text("from .evolve import run\nfrom .views import figures\nfrom .cli import main\n")
    (src / "views").mkdir()
    up_to_api = src / "views" / "door.py"
    up_to_api.write_text(
        "from .. import api, __version__\nfrom vmcbraid.api import solve\nfrom vmcbraid import read_log\n"
    )
    assert layer_violations(api, src) == ["api.py:3: layer 'api' imports 'vmcbraid.cli' from the higher layer 'cli'"]
    assert layer_violations(up_to_api, src) == [
        "views/door.py:1: layer 'views' imports 'vmcbraid.api' from the higher layer 'api'",
        "views/door.py:2: layer 'views' imports 'vmcbraid.api' from the higher layer 'api'",
    ]
    assert api_importers(src, {"solve", "read_log"}) == [
        "views/door.py:1: imports vmcbraid.api",
        "views/door.py:2: imports vmcbraid.api",
        "views/door.py:3: imports vmcbraid.read_log",
    ]


# --- import circles and late imports --------------------------------------------------------------
def _modules(src: Path) -> dict[str, Path]:
    """Every module of the package by dotted name (a package by its ``__init__``)."""
    out = {}
    for p in sorted(src.rglob("*.py")):
        parts = list(p.relative_to(src.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts.pop()
        out[".".join(parts)] = p
    return out


def _is_type_checking(node: ast.If) -> bool:
    return "TYPE_CHECKING" in ast.unparse(node.test)


def import_edges(src: Path = SRC) -> dict[str, list[tuple[str, int, str]]]:
    """Per module, the package's modules it imports: ``(module, line, where)`` with ``where`` one
    of ``top`` (at import time), ``late`` (inside a function) or ``typing`` (under TYPE_CHECKING).

    ``from .x import name`` is an edge to the module ``x.name`` when there is one, else to ``x``
    (its ``__init__`` for a package): the module whose code the name comes from.
    """
    modules = _modules(src)

    def known(name: str) -> str | None:
        while name and name not in modules:
            name = name.rpartition(".")[0]
        return name or None

    edges: dict[str, list[tuple[str, int, str]]] = {}
    for mod, path in modules.items():
        pkg = mod.split(".") if path.name == "__init__.py" else mod.split(".")[:-1]
        out: list[tuple[str, int, str]] = []

        def visit(node: ast.AST, where: str, pkg: list[str] = pkg, out: list[tuple[str, int, str]] = out) -> None:
            for n in ast.iter_child_nodes(node):
                w = where
                if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)) and where == "top":
                    w = "late"
                elif isinstance(n, ast.If) and _is_type_checking(n):
                    w = "typing"
                if isinstance(n, ast.Import):
                    for a in n.names:
                        target = known(a.name) if a.name.split(".")[0] == "vmcbraid" else None
                        if target:
                            out.append((target, n.lineno, w))
                elif isinstance(n, ast.ImportFrom):
                    base = pkg[: len(pkg) - n.level + 1] if n.level else []
                    name = ".".join(base + ([n.module] if n.module else []))
                    if name.split(".")[0] == "vmcbraid":
                        for a in n.names:
                            target = known(f"{name}.{a.name}") if f"{name}.{a.name}" in modules else known(name)
                            if target:
                                out.append((target, n.lineno, w))
                visit(n, w)

        visit(ast.parse(path.read_text(), str(path)), "top")
        edges[mod] = out
    return edges


def import_circles(src: Path = SRC, exempt: Collection[str] = ()) -> list[str]:
    """Every circle of imports between modules (late and TYPE_CHECKING imports count: they only
    hide a circle), each as its modules and the imports that close it; none inside ``exempt``."""
    edges = import_edges(src)
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    circles: list[list[str]] = []

    def strong(v: str) -> None:  # Tarjan's strongly connected components
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w, _, _ in edges[v]:
            if w == v:
                continue
            if w not in index:
                strong(w)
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
                circles.append(sorted(comp))

    for v in edges:
        if v not in index:
            strong(v)
    out = []
    for comp in sorted(circles):
        if all(m.split(".")[1] in exempt for m in comp if "." in m):
            continue
        inside = set(comp)
        how = [
            f"{m.removeprefix('vmcbraid.')}:{line} imports {t.removeprefix('vmcbraid.')}"
            + ("" if where == "top" else f" ({where})")
            for m in comp
            for t, line, where in edges[m]
            if t in inside and t != m
        ]
        out.append(f"circle of {len(comp)} modules: " + "; ".join(how))
    return out


_PRAGMA = re.compile(r"#\s*(type:\s*ignore(\[[^\]]*\])?|noqa(:\s*[A-Z0-9, ]+)?|pragma:[^#]*)")


def _says_why(line: str) -> bool:
    """True when the line has a comment other than a tool's pragma (type: ignore, noqa)."""
    _, hash_, comment = line.partition("#")
    return bool(hash_) and bool(_PRAGMA.sub("", "#" + comment).strip(" #-"))


_SILENCER = re.compile(r"#\s*(type:\s*ignore|noqa)\b")

PRAGMA_ROOTS = ("src", "tests", "benchmarks", "scripts")


def silencers_without_reason(root: Path = ROOT, exempt: tuple[str, ...] = ()) -> list[str]:
    """Lines of the project's Python (``src``, ``tests``, ``benchmarks``, the Python ``scripts``)
    that silence a checker (``# type: ignore``, ``# noqa``) without a comment saying why."""
    bad = []
    for top in PRAGMA_ROOTS:
        for path in sorted((root / top).rglob("*")):
            rel = path.relative_to(root).as_posix()
            if not path.is_file() or rel.startswith(exempt) or "__pycache__" in rel:
                continue
            if path.suffix != ".py" and not path.read_bytes().startswith(b"#!/usr/bin/env python"):
                continue
            for i, line in enumerate(path.read_text().splitlines(), 1):
                if _SILENCER.search(line) and not _says_why(line):
                    bad.append(f"{rel}:{i}: {line.strip()}")
    return bad


def test_every_silenced_check_says_why():
    assert silencers_without_reason() == []


def uncommented_lazy_imports(src: Path = SRC) -> list[str]:
    """Imports of packages from outside the standard library inside functions (a heavy or
    optional package loaded only when needed) without a comment saying why: on the import's
    line or on the line above its group of imports."""
    std = sys.stdlib_module_names
    bad = []
    for path in sorted(src.rglob("*.py")):
        text = path.read_text()
        lines = text.splitlines()

        def commented(node: ast.stmt, body: list[ast.stmt], lines: list[str] = lines) -> bool:
            first = node
            for prev in reversed(body[: body.index(node)]):  # the group of imports it belongs to
                if not isinstance(prev, (ast.Import, ast.ImportFrom)) or prev.end_lineno != first.lineno - 1:
                    break
                first = prev
            spans = range(first.lineno - 1, (node.end_lineno or node.lineno))
            if any(_says_why(lines[i]) for i in spans):
                return True
            above = lines[first.lineno - 2].strip() if first.lineno >= 2 else ""
            return above.startswith("#") and _says_why(above)

        def visit(node: ast.AST, late: bool, path: Path = path) -> None:
            body = getattr(node, "body", None)
            for n in ast.iter_child_nodes(node):
                in_fn = late or isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef))
                if late and isinstance(n, (ast.Import, ast.ImportFrom)) and isinstance(body, list) and n in body:
                    names = [a.name for a in n.names] if isinstance(n, ast.Import) else [n.module or ""]
                    outside = [m for m in names if not n.__dict__.get("level") and m.split(".")[0] not in std]
                    outside = [m for m in outside if m.split(".")[0] != "vmcbraid"]
                    if outside and not commented(n, body):
                        bad.append(f"{path.relative_to(src)}:{n.lineno}: lazy import of {outside[0]} without a comment")
                visit(n, in_fn)

        visit(ast.parse(text, str(path)), False)
    return bad


def test_no_import_circle_inside_a_package():
    assert import_circles() == []


def test_every_lazy_import_of_an_optional_package_says_why():
    assert uncommented_lazy_imports() == []


def test_the_circle_and_lazy_import_checks_catch_violations(tmp_path):
    src = tmp_path / "vmcbraid"
    (src / "cli").mkdir(parents=True)
    (src / "cli" / "__init__.py").write_text("from . import run\n")
    (src / "cli" / "run.py").write_text(
        "def go():\n    import numpy as np\n    from . import helper  # hides the circle\n\n    # plotly is heavy\n"
        "    import plotly\n    import plotly.io\n\n    import scipy  # type: ignore[import-untyped]\n"
        "    return helper, np, plotly, scipy\n"
    )
    (src / "cli" / "helper.py").write_text("from vmcbraid.cli import run\n")
    (src / "model").mkdir()
    (src / "model" / "a.py").write_text("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from .b import B\n")
    (src / "model" / "b.py").write_text("from .a import A\n")
    assert import_circles(src) == [
        "circle of 2 modules: cli.helper:1 imports cli.run; cli.run:3 imports cli.helper (late)",
        "circle of 2 modules: model.a:3 imports model.b (typing); model.b:1 imports model.a",
    ]
    assert import_circles(src, exempt={"model"}) == [import_circles(src)[0]]
    (tmp_path / "tests").mkdir()
    (tmp_path / "tests" / "test_x.py").write_text(
        "a = 1  # type: ignore[assignment]\nb = 2  # noqa: E501\nc = 3  # noqa: F401  # re-exported\n"
        "d = 4  # type: ignore[misc]  # a decorator without hints\n"
    )
    (tmp_path / "scripts").mkdir()
    (tmp_path / "scripts" / "tool").write_text("#!/usr/bin/env python3\nimport os  # noqa\n")
    assert silencers_without_reason(tmp_path, exempt=("vmcbraid/cli/",)) == [
        "tests/test_x.py:1: a = 1  # type: ignore[assignment]",
        "tests/test_x.py:2: b = 2  # noqa: E501",
        "scripts/tool:2: import os  # noqa",
    ]
    assert uncommented_lazy_imports(src) == [
        "cli/run.py:2: lazy import of numpy without a comment",
        "cli/run.py:9: lazy import of scipy without a comment",  # a pragma says nothing of why
    ]
