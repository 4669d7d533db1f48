"""What a command loads before it does its work: a module's runtime (``node run``) and the
command line itself start without numpy, the solver, the twin or any plotting stack.

Each check runs the real command in a fresh interpreter and looks at ``sys.modules`` at its
end; a command that does need numpy (``solve``) shows that the check sees it.
"""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import ROOT

HEAVY = (
    "numpy",
    "scipy",
    "pandas",
    "matplotlib",
    "dash",
    "plotly",
    "trimesh",
    "vmcbraid.model.solver",
    "vmcbraid.model.multistart",
    "vmcbraid.twin",
    "vmcbraid.views",
    "vmcbraid.station.aggregator",
    "zmq",
    "vmcbraid.evolve",
    "vmcbraid.calibrate",
)
"""Packages (and the package's own solver and higher layers) a module's runtime never needs
(pyzmq only with a station to talk to)."""

_RUN = """
import json, sys
from vmcbraid.cli import main
code = main(sys.argv[2:])
with open(sys.argv[1], "w") as f:
    json.dump({"code": code, "modules": sorted(sys.modules)}, f)
"""


def loaded_by(args: list[str], tmp_path: Path) -> tuple[int, set[str]]:
    """The exit code of ``vmcbraid ARGS`` run in a fresh interpreter, and the modules it loaded."""
    out = tmp_path / "modules.json"
    proc = subprocess.run(
        [sys.executable, "-c", _RUN, str(out), *args], cwd=tmp_path, capture_output=True, text=True, timeout=300
    )
    assert out.exists(), proc.stderr
    doc = json.loads(out.read_text())
    return doc["code"], set(doc["modules"])


def heavy_among(modules: set[str]) -> list[str]:
    """The names of :data:`HEAVY` (or their submodules) among ``modules``."""
    return sorted(h for h in HEAVY if any(m == h or m.startswith(h + ".") for m in modules))


def test_node_run_reaches_its_iterations_without_numpy_the_solver_or_plotting(tmp_path):
    code, _ = loaded_by(["node", "init", str(tmp_path / "config")], tmp_path)
    assert code == 0
    code, modules = loaded_by(
        [
            "node",
            "run",
            "--mock",
            "--genome",
            str(tmp_path / "config" / "genome.toml"),
            "--wiring",
            str(tmp_path / "config" / "wiring.toml"),
            "--state",
            str(tmp_path / "state.json"),
            "--log",
            str(tmp_path / "log"),
            "--iterations",
            "2",
            "--quiet",
        ],
        tmp_path,
    )
    assert code == 0
    assert (tmp_path / "state.json").exists()  # it ran its iterations on the mock hardware
    assert {"vmcbraid.node.runtime", "vmcbraid.model.vmc", "gpiozero"} <= modules
    assert heavy_among(modules) == []


@pytest.mark.parametrize("args", [["--help"], ["node", "run", "--help"], ["--version"]])
def test_the_command_line_is_built_without_numpy(tmp_path, args):
    code, modules = loaded_by(args, tmp_path)
    assert code == 0
    assert heavy_among(modules) == []
    assert "vmcbraid.node.runtime" not in modules  # a subcommand's code loads when it runs


def test_the_check_sees_numpy_where_a_command_needs_it(tmp_path):
    code, modules = loaded_by(["solve", str(ROOT / "examples" / "paper-five-modules.toml"), "--json"], tmp_path)
    assert code == 0
    assert heavy_among(modules) == ["numpy", "vmcbraid.model.multistart", "vmcbraid.model.solver"]


def test_the_model_loads_each_name_on_first_use(tmp_path):
    probe = (
        "import sys, json\n"
        "from vmcbraid.model import ConfigError, Genome\n"
        "before = sorted(m for m in sys.modules if m.startswith(('numpy', 'vmcbraid.model.')))\n"
        "from vmcbraid.model import solve\n"
        "import vmcbraid.model.solver as s\n"
        "print(json.dumps({'before': before, 'same': solve is s.solve}))\n"
    )
    proc = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True, timeout=300)
    doc = json.loads(proc.stdout)
    assert doc["before"] == ["vmcbraid.model.errors", "vmcbraid.model.genome", "vmcbraid.model.reader"]
    assert doc["same"]


def test_the_model_names_are_the_ones_its_modules_define():
    import vmcbraid.model as model

    with pytest.raises(AttributeError, match="no attribute 'nonesuch'"):
        _ = model.nonesuch
    assert set(model._MODULE_OF) == set(model.__all__)
    assert set(dir(model)) >= set(model.__all__)
    # the names type checkers see (the TYPE_CHECKING imports) are the ones loaded at run time
    tree = ast.parse((ROOT / "src" / "vmcbraid" / "model" / "__init__.py").read_text())
    typing_block = next(n for n in tree.body if isinstance(n, ast.If) and "TYPE_CHECKING" in ast.unparse(n.test))
    seen = {a.name: node.module for node in typing_block.body if isinstance(node, ast.ImportFrom) for a in node.names}
    assert seen == model._MODULE_OF
    for name, module in model._MODULE_OF.items():
        assert getattr(model, name) is getattr(__import__(f"vmcbraid.model.{module}", fromlist=[name]), name)
