"""The checkpoint of ``vmcbraid evolve run`` (issue 21, item 7): JSON replayed through a fresh
CMA-ES, never unpickled. A crafted pickle is refused unopened, a FIFO at once, another config's
checkpoint before any of its fields is read, and every tampered field is one located error;
a bounded fuzz corpus over every value of a real checkpoint ends in a located error or a resume."""

from __future__ import annotations

import copy
import json
import os
import pickle
import random
import shutil
from pathlib import Path

import pytest

from test_evolve import outputs, small_config
from vmcbraid.cli import main
from vmcbraid.evolve import checkpoint as checkpoint_module
from vmcbraid.evolve.checkpoint import CHECKPOINT, points_digest
from vmcbraid.evolve.config import load_evolve_config
from vmcbraid.evolve.executors import SerialExecutor
from vmcbraid.evolve.problem import Problem
from vmcbraid.evolve.run import load_state, run_search
from vmcbraid.model import ConfigError


class _Crafted:
    """A pickle that, when loaded, writes a marker file (what a hostile checkpoint could do)."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (Path.write_text, (self.marker, "pwned"))


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    """A finished 3-generation search: its config, folder and outputs."""
    tmp = tmp_path_factory.mktemp("checkpoint")
    cfg_path = small_config(tmp, generations=3, population=5, budget=4)
    cfg = load_evolve_config(cfg_path)
    run_search(cfg, tmp / "out", SerialExecutor(Problem.from_config(cfg)), progress=False)
    return cfg_path, cfg, tmp / "out", outputs(tmp / "out")


def _copy(saved, tmp_path: Path) -> tuple[Path, dict]:
    out = tmp_path / "o"
    shutil.copytree(saved[2], out)
    return out, json.loads((out / CHECKPOINT).read_text())


def _error(cfg, out: Path) -> ConfigError:
    with pytest.raises(ConfigError) as e:
        load_state(out, cfg)
    return e.value


@pytest.mark.slow
def test_the_checkpoint_is_json_and_a_resume_replays_it_to_the_same_state(saved, tmp_path):
    _, cfg, out, _ = saved
    doc = json.loads((out / CHECKPOINT).read_text())
    assert doc["format"] == "vmcbraid.evolve-checkpoint" and doc["kind"] == "cma-es"
    assert doc["fingerprint"] == cfg.fingerprint() and len(doc["generations"]) == 3
    assert not (out / "checkpoint.pickle").exists()
    state = load_state(out, cfg)
    assert state is not None and state.generation == 3 and state.evaluations == 1 + 3 * 5
    # extending the finished run by two generations equals a run of five from the start
    longer = small_config(tmp_path, generations=5, population=5, budget=4)
    o2, _ = _copy(saved, tmp_path)
    assert main(["evolve", "run", str(longer), "--out", str(o2), "--workers", "1", "--no-progress"]) == 0
    fresh = load_evolve_config(longer)
    run_search(fresh, tmp_path / "five", SerialExecutor(Problem.from_config(fresh)), progress=False)
    assert outputs(o2) == outputs(tmp_path / "five")


def test_a_crafted_pickle_is_refused_and_never_opened(saved, tmp_path, capsys):
    cfg_path, cfg, _, _ = saved
    marker = tmp_path / "marker"
    crafted = pickle.dumps(_Crafted(marker))
    o = tmp_path / "fresh"
    o.mkdir()
    (o / "checkpoint.pickle").write_bytes(crafted)
    assert main(["evolve", "run", str(cfg_path), "--out", str(o), "--workers", "1", "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith(f"vmcbraid: error: {o / 'checkpoint.pickle'}: ") and "pickle" in err[-1]
    assert not marker.exists()
    # beside a checkpoint of this version, the pickle is left alone (the JSON one is resumed)
    o2, _ = _copy(saved, tmp_path)
    (o2 / "checkpoint.pickle").write_bytes(crafted)
    assert load_state(o2, cfg).generation == 3
    assert not marker.exists()


def test_a_fifo_or_a_folder_as_checkpoint_is_refused_at_once(saved, tmp_path):
    cfg = saved[1]
    o = tmp_path / "fifo"
    o.mkdir()
    os.mkfifo(o / CHECKPOINT)
    e = _error(cfg, o)
    assert e.source == str(o / CHECKPOINT) and "FIFO" in str(e)
    d = tmp_path / "dir"
    (d / CHECKPOINT).mkdir(parents=True)
    assert "folder" in str(_error(cfg, d))


def test_a_checkpoint_larger_than_the_bound_is_refused_unread(saved, tmp_path, monkeypatch):
    out, _ = _copy(saved, tmp_path)
    monkeypatch.setattr(checkpoint_module, "MAX_CHECKPOINT_BYTES", 100)
    e = _error(saved[1], out)
    assert e.source == str(out / CHECKPOINT) and "at most 100 bytes" in str(e)


def test_the_fingerprint_is_checked_before_any_other_field(saved, tmp_path):
    out, doc = _copy(saved, tmp_path)
    doc["fingerprint"] = "0" * 16
    doc["generations"] = "junk that is never looked at"
    (out / CHECKPOINT).write_text(json.dumps(doc))
    e = _error(saved[1], out)
    assert e.source == saved[1].source and "another config" in str(e)


def _tamper(doc: dict, path: tuple, value) -> dict:
    d = copy.deepcopy(doc)
    t = d
    for k in path[:-1]:
        t = t[k]
    t[path[-1]] = value
    return d


TAMPERED = [
    (("generations", 1, "fitness", 2), float("nan"), "generations[1].fitness[2]", "finite"),
    (("generations", 1, "fitness", 2), "x", "generations[1].fitness[2]", "number"),
    (("generations", 0, "fitness"), [0.1], "generations[0].fitness", "5 fitness values"),
    (("generations", 0, "errors"), {"99": "boom"}, "generations[0].errors.99", "index"),
    (("generations", 0, "best", "index"), -1, "generations[0].best.index", "range"),
    (("generations", 2, "asked"), "0" * 32, "generations[2].asked", "other points"),
    (("generations", 0, "best", "objectives"), {"light": 1.0}, "generations[0].best.objectives", "objectives"),
    (("generations", 0, "spare"), 1, "generations[0].spare", "unknown"),
    (("generations",), {"0": {}}, "generations", "tables"),
    (("start", "fitness"), 1e999, "start.fitness", "finite"),
    (("start", "error"), "x" * 200_000, "start.error", "at most"),
    (("start", "ports"), [1, 2], "start.ports", "leaf ports"),
    (("version",), 2, "version", "unsupported"),
    (("kind",), "map-elites", "kind", "map-elites"),
]


@pytest.mark.parametrize("path,value,key,words", TAMPERED, ids=[t[2] + ":" + str(t[1])[:12] for t in TAMPERED])
def test_a_tampered_field_is_one_located_error(saved, tmp_path, path, value, key, words):
    out, doc = _copy(saved, tmp_path)
    text = json.dumps(_tamper(doc, path, value), indent=1)
    (out / CHECKPOINT).write_text(text)
    e = _error(saved[1], out)
    assert e.source == str(out / CHECKPOINT) and e.key == key and words in str(e), str(e)
    assert e.line is not None and 1 <= e.line <= text.count("\n") + 1


def test_a_changed_ranking_is_caught_by_the_next_generations_digest(saved, tmp_path):
    """CMA-ES is told ranks: fitness values swapped in generation 1 make generation 2 ask
    other points, which its saved digest refuses."""
    out, doc = _copy(saved, tmp_path)
    g = doc["generations"][0]
    others = [i for i in range(5) if i != g["best"]["index"] and g["fitness"][i] is not None]
    i, j = others[0], others[-1]
    assert g["fitness"][i] != g["fitness"][j]
    g["fitness"][i], g["fitness"][j] = g["fitness"][j], g["fitness"][i]
    (out / CHECKPOINT).write_text(json.dumps(doc, indent=1))
    e = _error(saved[1], out)
    assert e.key == "generations[1].asked"


def test_points_digest_tells_apart_the_last_bit():
    a = [[0.5, 0.25], [0.125, 1.0]]
    b = [[0.5, 0.25], [0.125, 1.0 - 2**-53]]
    assert points_digest(a) == points_digest([list(x) for x in a]) and points_digest(a) != points_digest(b)
    assert points_digest([[0.5, 0.25]]) != points_digest([[0.5], [0.25]])


HOSTILE = [
    None,
    True,
    -1,
    0,
    2**63,
    1e308,
    -1e308,
    float("nan"),
    float("inf"),
    "",
    "x",
    "RPN1\n",
    "A" * 300,
    [],
    [1],
    {},
    {"a": 1},
    [[[[[[[[[[[[[[[[[[1]]]]]]]]]]]]]]]]]],
]


def _leaves(v, path=()):
    if isinstance(v, dict):
        for k, x in v.items():
            yield from _leaves(x, path + (k,))
    elif isinstance(v, list) and v:
        for i, x in enumerate(v):
            yield from _leaves(x, path + (i,))
    yield path


@pytest.mark.slow
def test_a_bounded_fuzz_corpus_over_every_value_of_a_checkpoint(saved, tmp_path):
    """Every value and table of a real checkpoint replaced by each hostile value, plus
    truncations and flipped bytes: each ends in a located error of the checkpoint (or of the
    config, for a changed fingerprint) or in a resume; never another exception."""
    cfg = saved[1]
    out, doc = _copy(saved, tmp_path)
    text = (saved[2] / CHECKPOINT).read_bytes()
    rng = random.Random(20261221)
    cases: list[bytes] = []
    for path in _leaves(doc):
        if not path:
            continue
        for v in rng.sample(HOSTILE, 6):
            cases.append(json.dumps(_tamper(doc, path, v), indent=1).encode())
    cases += [text[: rng.randrange(len(text))] for _ in range(20)]
    for _ in range(20):
        b = bytearray(text)
        for _ in range(3):
            b[rng.randrange(len(b))] = rng.randrange(256)
        cases.append(bytes(b))
    counts = {"located": 0, "resumed": 0}
    for data in cases:
        (out / CHECKPOINT).write_bytes(data)
        try:
            state = load_state(out, cfg)
        except ConfigError as e:
            assert e.source in (str(out / CHECKPOINT), cfg.source), e
            assert e.source == cfg.source or e.line is not None or e.key is not None or "UTF-8" in str(e), e
            counts["located"] += 1
        else:
            assert state is not None and 0 <= state.generation <= 3
            counts["resumed"] += 1
    assert counts["located"] > 0.8 * len(cases) and counts["located"] + counts["resumed"] == len(cases)


def test_vmcbraid_check_replays_a_checkpoint_with_the_config_its_run_recorded(saved, tmp_path, capsys):
    out, doc = _copy(saved, tmp_path)
    assert main(["check", str(out / CHECKPOINT)]) == 0
    assert "3 generations replayed, 16 evaluations" in capsys.readouterr().out
    doc["generations"][1]["best"]["index"] = 7
    (out / CHECKPOINT).write_text(json.dumps(doc, indent=1))
    assert main(["check", str(out / CHECKPOINT)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"vmcbraid: error: {out / CHECKPOINT}:") and "generations[1].best.index" in err
    (out / "run.json").write_text('{"format": "vmcbraid.evolve-run", "version": 1, "config": 5}')
    assert main(["evolve", "check", str(out)]) == 2
    assert f"{out / 'run.json'}:1: config: expected a string" in capsys.readouterr().err
