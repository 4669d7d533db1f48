"""Every command of the README (and the runnable blocks of docs/*.md) runs as written.

The convention (also at the top of README.md, and in docs/architecture.md):

* every ```` ```sh ```` block of README.md is run; a block right after a line
  ``<!-- not run: REASON -->`` is not (it needs a Pi, root, the network, or minutes);
* a ```` ```sh ```` block of a docs/*.md file is run only right after a line ``<!-- run -->``;
* each block runs on its own fresh copy of the repository, its commands in order (a block uses
  only what its own commands make, as a reader who copies that one block has); the blocks of a
  file run side by side (:data:`BLOCKS_AT_ONCE` at a time);
* each command line (``\\`` continuations joined) runs with ``bash -c`` in the copy and must
  exit 0. Commands that run until stopped (``demo``, ``station listen``, ``station dashboard``)
  are bounded by ``VMCBRAID_RUN_FOR`` (set here; they stop as by Ctrl-C and exit 0); the
  fixed ports 5556 and 8050 in a command are replaced by free ones, other ones for each block
  (tests never bind a fixed port).
"""

from __future__ import annotations

import os
import re
import shutil
import socket
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from contextlib import ExitStack
from pathlib import Path

import pytest

from conftest import ROOT

RUN_FOR = "3"  # seconds a command that runs until stopped is given
BLOCKS_AT_ONCE = 3
"""Blocks of one file run side by side: most of a block's time is its commands waiting (a
command bounded by RUN_FOR, an evolve run's worker processes), and the README's blocks one
after another would be the suite's longest test."""
NOT_RUN = re.compile(r"^<!--\s*not run:\s*(.+?)\s*-->\s*$")
RUN = re.compile(r"^<!--\s*run\s*-->\s*$", re.M)
# never run, whatever the marks say: they would change the environment the test runs in (an
# editable install from the copy) or the machine, or run the test suite itself
NEVER = re.compile(r"(^|[;&|]\s*)(sudo\s|pip3?\s+install|\S*python3?\s+-m\s+pip\s|make(\s|$))")

pytestmark = [pytest.mark.slow, pytest.mark.timeout(900)]


def shell_blocks(text: str, default_run: bool) -> list[tuple[int, list[tuple[int, str]], str | None]]:
    """``(line, commands, why_not)`` of every ```sh block: its commands with their lines, and
    the reason it is not run (None: it is run)."""
    lines = text.splitlines()
    out = []
    i = 0
    while i < len(lines):
        if lines[i].strip() in ("```sh", "```bash", "```shell"):
            before = lines[i - 1].strip() if i else ""
            m = NOT_RUN.match(before)
            why = m.group(1) if m else (None if default_run or RUN.match(before) else "not marked <!-- run -->")
            start = i + 1
            j = start
            while j < len(lines) and lines[j].strip() != "```":
                j += 1
            cmds: list[tuple[int, str]] = []
            buf, first = "", 0
            for k in range(start, j):
                ln = lines[k]
                if not buf:
                    first = k + 1
                if ln.rstrip().endswith("\\"):
                    buf += ln.rstrip()[:-1] + " "
                    continue
                buf += ln
                if buf.strip() and not buf.strip().startswith("#"):
                    cmds.append((first, buf.strip()))
                buf = ""
            out.append((start, cmds, why))
            i = j + 1
        else:
            i += 1
    return out


def _free_ports(n: int) -> list[int]:
    """``n`` different free ports (all held open until all are found)."""
    with ExitStack() as stack:
        socks = [stack.enter_context(socket.socket()) for _ in range(n)]
        for s in socks:
            s.bind(("127.0.0.1", 0))
        return [int(s.getsockname()[1]) for s in socks]


def _fresh_copy(dest: Path) -> Path:
    """The repository's tracked files (as a fresh clone has them), with the test's venv."""
    files = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True).stdout.split(b"\0")
    for f in (x.decode() for x in files if x):
        src, dst = ROOT / f, dest / f
        if src.is_symlink():
            dst.parent.mkdir(parents=True, exist_ok=True)
            os.symlink(os.readlink(src), dst)
        elif src.is_file():
            dst.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dst)
    (dest / ".venv").symlink_to(Path(sys.prefix))
    return dest


def _run_block(doc: str, cmds: list[tuple[int, str]], copy: Path, env: dict[str, str], ports: dict[str, str]):
    """Run one block's commands in order in ``copy``: ``(commands run, failures)``."""
    failures = []
    ran = 0
    for line, cmd in cmds:
        if NEVER.search(cmd):
            failures.append(
                f"{doc}:{line}: {cmd}\n  installs packages, needs root or runs make: put it in a block "
                "marked <!-- not run: REASON -->"
            )
            continue
        run = re.sub(r"\b(5556|8050)\b", lambda m: ports[m.group(1)], cmd)
        try:
            r = subprocess.run(["bash", "-c", run], cwd=copy, env=env, capture_output=True, text=True, timeout=240)
        except subprocess.TimeoutExpired:
            failures.append(f"{doc}:{line}: {cmd}\n  did not finish in 240 s")
            continue
        ran += 1
        if r.returncode != 0 or "Traceback" in r.stderr:
            tail = "\n  ".join((r.stderr or r.stdout).strip().splitlines()[-6:])
            failures.append(f"{doc}:{line}: {cmd}\n  exit {r.returncode}\n  {tail}")
    return ran, failures


def _run_file(doc: str, default_run: bool, tmp_path: Path) -> list[str]:
    text = (ROOT / doc).read_text(encoding="utf-8")
    blocks = [(line, cmds) for line, cmds, why in shell_blocks(text, default_run) if why is None]
    env = {
        **os.environ,
        "VMCBRAID_RUN_FOR": RUN_FOR,
        "PATH": f"{Path(sys.prefix) / 'bin'}:{os.environ['PATH']}",
        "PYTHONUNBUFFERED": "1",
        "MPLBACKEND": "Agg",
    }
    free = iter(_free_ports(2 * len(blocks)))
    jobs = [
        (doc, cmds, _fresh_copy(tmp_path / f"block-{line}"), env, {"5556": str(next(free)), "8050": str(next(free))})
        for line, cmds in blocks
    ]
    with ThreadPoolExecutor(BLOCKS_AT_ONCE) as pool:
        done = list(pool.map(lambda job: _run_block(*job), jobs))
    assert sum(ran for ran, _ in done), f"{doc}: no command ran"
    return [f for _, failures in done for f in failures]


def test_shell_blocks_parse_the_convention():
    text = (
        "x\n```sh\na --b \\\n  c   # note\n# only a comment\n\nd\n```\n<!-- not run: needs a Pi -->\n```sh\nsudo x\n```\n"
        "<!-- run -->\n```sh\ny\n```\n```sh\nz\n```\n"
    )
    blocks = shell_blocks(text, default_run=False)
    assert [(cmds, why) for _, cmds, why in blocks] == [
        ([(3, "a --b    c   # note"), (7, "d")], "not marked <!-- run -->"),
        ([(11, "sudo x")], "needs a Pi"),
        ([(15, "y")], None),
        ([(18, "z")], "not marked <!-- run -->"),
    ]
    assert [why for _, _, why in shell_blocks(text, default_run=True)] == [None, "needs a Pi", None, None]
    for cmd in (
        "pip install -e '.[evolve]'",
        "sudo vmcbraid x",
        "make demo",
        ".venv/bin/python -m pip install x",
        "a; make test",
    ):
        assert NEVER.search(cmd), cmd
    for cmd in (
        "vmcbraid node install-service --dry-run",
        ".venv/bin/python benchmarks/link.py",
        "vmcbraid demo --make",
    ):
        assert not NEVER.search(cmd), cmd


def test_readme_commands_run_as_written(tmp_path):
    failures = _run_file("README.md", True, tmp_path)
    assert not failures, "README commands that fail when copied:\n" + "\n".join(failures)


DOCS = sorted(
    p.name for p in (ROOT / "docs").glob("*.md") if RUN.search((ROOT / "docs" / p.name).read_text(encoding="utf-8"))
)


@pytest.mark.parametrize("doc", DOCS)
def test_runnable_docs_commands_run_as_written(doc, tmp_path):
    failures = _run_file(f"docs/{doc}", False, tmp_path)
    assert not failures, f"docs/{doc} commands that fail when copied:\n" + "\n".join(failures)


def test_every_readme_block_is_run_or_says_why_not():
    for line, cmds, why in shell_blocks((ROOT / "README.md").read_text(encoding="utf-8"), True):
        assert cmds, f"README.md:{line}: an empty shell block"
        assert why is None or len(why) > 8, f"README.md:{line}: say why the block is not run"
