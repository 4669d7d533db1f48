"""Malformed genome and structure files give one clear error naming the file and key."""

import json
import subprocess
import sys
import textwrap

import pytest

from conftest import EXAMPLES, VMCBRAID
from vmcbraid.files import load_genome, load_structure
from vmcbraid.model import ConfigError, Genome

GOOD_GENOME = Genome.PAPER.to_toml()

GOOD_STRUCTURE = textwrap.dedent(
    """\
    format = "vmcbraid.structure"
    version = 1

    [[module]]
    id = "RPN1"
    light = [0.5, 0.5]

    [[module]]
    id = "RPN2"
    parent = ["RPN1-1"]

    [[module]]
    id = "RPN3"
    parent = ["RPN2-2"]
    """
)


def _write(tmp_path, name, text):
    p = tmp_path / name
    p.write_text(text)
    return p


GENOME_CASES = {
    "missing key": (GOOD_GENOME.replace("beta = 2.0\n", ""), "beta", "missing"),
    "wrong type": (GOOD_GENOME.replace("alpha = 0.9", 'alpha = "fast"'), "alpha", "expected a number"),
    "alpha out of range": (GOOD_GENOME.replace("alpha = 0.9", "alpha = 1.5"), "alpha", "(0, 1]"),
    "alpha zero": (GOOD_GENOME.replace("alpha = 0.9", "alpha = 0.0"), "alpha", "(0, 1]"),
    "beta not positive": (GOOD_GENOME.replace("beta = 2.0", "beta = -1.0"), "beta", "(0, 1000]"),
    "weight too large": (GOOD_GENOME.replace("rho_c = 0.9", "rho_c = 1e308"), "rho_c", "[-1000000, 1000000]"),
    "not finite": (GOOD_GENOME.replace("rho_c = 0.9", "rho_c = nan"), "rho_c", "finite"),
    "unknown key": (GOOD_GENOME + "gamma = 1.0\n", "gamma", "unknown key"),
    "not TOML": ("omega_c = = 1\n", None, "not valid TOML"),
    "no format": (GOOD_GENOME.replace('format = "vmcbraid.genome"\n', ""), "format", "missing"),
    "foreign file": (GOOD_STRUCTURE, "format", "not a genome file"),
    "future version": (GOOD_GENOME.replace("version = 1", "version = 9"), "version", "unsupported version 9"),
}


@pytest.mark.parametrize("case", sorted(GENOME_CASES))
def test_bad_genome_files(tmp_path, case):
    text, key, words = GENOME_CASES[case]
    path = _write(tmp_path, "g.toml", text)
    with pytest.raises(ConfigError) as info:
        load_genome(path)
    err = info.value
    assert err.source == str(path)
    assert str(path) in str(err)
    if key:
        assert err.key == key and key in str(err)
    assert words in str(err)


def test_genome_error_names_the_line(tmp_path):
    path = _write(tmp_path, "g.toml", GOOD_GENOME.replace("alpha = 0.9", "alpha = 2"))
    with pytest.raises(ConfigError) as info:
        load_genome(path)
    line = GOOD_GENOME.splitlines().index("alpha = 0.9") + 1
    assert info.value.line == line
    assert f"g.toml:{line}: alpha:" in str(info.value)


STRUCTURE_CASES = {
    "missing id": (GOOD_STRUCTURE.replace('id = "RPN3"\n', ""), "module[2].id", "missing key 'id'"),
    "wrong type": (GOOD_STRUCTURE.replace("light = [0.5, 0.5]", 'light = "bright"'), "module[0].light", "two numbers"),
    "out of range": (
        GOOD_STRUCTURE.replace("light = [0.5, 0.5]", "light = [0.5, 1.5]"),
        "module[0].light",
        "out of range",
    ),
    "port used twice": (
        GOOD_STRUCTURE.replace('parent = ["RPN2-2"]', 'parent = ["RPN1-1"]'),
        "module[2].parent",
        "used twice",
    ),
    "cycle": (
        GOOD_STRUCTURE.replace('id = "RPN1"\n', 'id = "RPN1"\nparent = ["RPN3-1"]\n'),
        "module[2].parent",
        "cycle",
    ),
    "unknown module": (
        GOOD_STRUCTURE.replace('parent = ["RPN2-2"]', 'parent = ["RPN9-2"]'),
        "module[2].parent",
        "unknown module 'RPN9'",
    ),
    "bad port": (GOOD_STRUCTURE.replace('parent = ["RPN2-2"]', 'parent = ["RPN2-3"]'), "module[2].parent", "leaf port"),
    "duplicate id": (GOOD_STRUCTURE.replace('id = "RPN3"', 'id = "RPN2"'), "module[2].id", "defined twice"),
    "fourth parent": (
        GOOD_STRUCTURE
        + '\n[[module]]\nid = "RPN4"\n\n[[module]]\nid = "RPN5"\nparent = ["RPN1-2", "RPN2-1", "RPN3-1", "RPN3-2"]\n',
        "module[4].parent",
        "fourth parent",
    ),
    "unknown key": (
        GOOD_STRUCTURE.replace('id = "RPN1"', 'id = "RPN1"\ncolour = "red"'),
        "module[0].colour",
        "unknown key",
    ),
    "not TOML": ("[[module]\nid = 1\n", None, "not valid TOML"),
    "no modules": ('format = "vmcbraid.structure"\nversion = 1\n', "module", "at least one [[module]]"),
    "foreign file": (GOOD_GENOME, "format", "not a structure file"),
    "bad constants": (
        GOOD_STRUCTURE + "\n[constants]\nl_max = 0\n",
        "constants.l_max",
        "expected an integer in [1, 1000000]",
    ),
}


@pytest.mark.parametrize("case", sorted(STRUCTURE_CASES))
def test_bad_structure_files(tmp_path, case):
    text, key, words = STRUCTURE_CASES[case]
    path = _write(tmp_path, "s.toml", text)
    with pytest.raises(ConfigError) as info:
        load_structure(path)
    err = info.value
    assert str(path) in str(err)
    if key:
        assert err.key == key and key in str(err)
    assert words in str(err)


def test_structure_error_names_the_line_of_the_module(tmp_path):
    text = GOOD_STRUCTURE.replace('parent = ["RPN2-2"]', 'parent = ["RPN9-2"]')
    path = _write(tmp_path, "s.toml", text)
    with pytest.raises(ConfigError) as info:
        load_structure(path)
    assert info.value.line == text.splitlines().index('parent = ["RPN9-2"]') + 1


def test_missing_file(tmp_path):
    with pytest.raises(ConfigError, match="file not found"):
        load_genome(tmp_path / "nope.toml")


def _cli(*args):
    return subprocess.run([*VMCBRAID, *args], capture_output=True, text=True, timeout=60)


@pytest.mark.parametrize("case", ["cycle", "not TOML", "unknown module"])
def test_cli_exits_nonzero_without_traceback(tmp_path, case):
    text, _key, words = STRUCTURE_CASES[case]
    path = _write(tmp_path, "s.toml", text)
    r = _cli("solve", str(path))
    assert r.returncode == 2
    assert "Traceback" not in r.stderr
    assert r.stderr.startswith("vmcbraid: error: ") and str(path) in r.stderr and words in r.stderr
    assert r.stdout == ""


def test_cli_bad_genome_exits_nonzero(tmp_path):
    s = _write(tmp_path, "s.toml", GOOD_STRUCTURE)
    g = _write(tmp_path, "g.toml", GOOD_GENOME.replace("beta = 2.0", "beta = 0"))
    r = _cli("solve", str(s), "--genome", str(g))
    assert r.returncode == 2 and "Traceback" not in r.stderr and "beta" in r.stderr


def test_cli_json_is_the_documented_object(tmp_path):
    s = _write(tmp_path, "s.toml", GOOD_STRUCTURE)
    r = _cli("solve", str(s), "--json")
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert set(doc) >= {"free_leaf_R", "V", "S", "suggestion", "iterations", "converged", "genome_checksum"}
    assert set(doc["free_leaf_R"]) == {"RPN1-2", "RPN2-1", "RPN3-1", "RPN3-2"}
    assert abs(sum(doc["free_leaf_R"].values()) - 1.0) < 1e-9
    best = max(doc["free_leaf_R"], key=doc["free_leaf_R"].get)
    assert doc["suggestion"]["port"] == best
    assert doc["genome_checksum"] == Genome.PAPER.checksum()
    assert len(doc["V"]) == 6 and set(doc["S"]) == {"RPN1", "RPN2", "RPN3"}


def test_cli_table_and_help(tmp_path):
    s = _write(tmp_path, "s.toml", GOOD_STRUCTURE)
    r = _cli("solve", str(s))
    assert r.returncode == 0
    lines = r.stdout.splitlines()
    assert any(line.startswith("add the next module at RPN") for line in lines)
    rows = [line.split() for line in lines if line.strip()[:1].isdigit()]
    assert [row[0] for row in rows] == ["1", "2", "3", "4"]
    shares = [float(row[3].rstrip("%")) for row in rows]
    assert shares == sorted(shares, reverse=True) and abs(sum(shares) - 100) < 0.5
    h = _cli("solve", "--help")
    assert h.returncode == 0 and "--genome" in h.stdout and "--json" in h.stdout
    v = _cli("--version")
    assert v.returncode == 0 and v.stdout.startswith("vmcbraid ")


def test_shipped_examples_load_and_solve():
    from vmcbraid.model import solve

    root = EXAMPLES
    g = load_genome(root / "genome-paper.toml")
    assert g == Genome.PAPER
    st, c = load_structure(root / "paper-five-modules.toml")
    assert len(st) == 5 and c.sigma == pytest.approx(1 / 16)
    sol = solve(st, g, c)
    assert sol.converged and abs(sum(sol.free_leaf_R.values()) - 1.0) < 1e-9


GENOME_PATH = str(EXAMPLES / "genome-paper.toml")


def test_a_missing_optional_package_is_one_clear_line(tmp_path):
    # as on a station PC installed with '.[station]' only: gpiozero is not there
    code = (
        "import sys; sys.modules['gpiozero'] = None\n"
        "from vmcbraid.cli import main\n"
        f"raise SystemExit(main(['node', 'run', '--mock', '--module', 'RPN1', '--iterations', '1', '--genome', {GENOME_PATH!r},"
        f" '--state', {str(tmp_path / 's.json')!r}, '--log', {str(tmp_path)!r}]))\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2, r.stderr
    assert "Traceback" not in r.stderr
    assert "needs the Python package 'gpiozero'" in r.stderr and "vmc-braid[pi]" in r.stderr


@pytest.mark.parametrize("opt, value", [("--tolerance", "-1"), ("--max-iterations", "0")])
def test_cli_solve_rejects_bad_numbers(tmp_path, opt, value):
    s = _write(tmp_path, "s.toml", GOOD_STRUCTURE)
    r = _cli("solve", str(s), opt, value)
    assert r.returncode == 2 and "Traceback" not in r.stderr and opt in r.stderr
