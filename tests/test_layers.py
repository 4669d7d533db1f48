"""The layers of docs/architecture.md: each package imports only those below it; the model is pure."""

import ast
import re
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
