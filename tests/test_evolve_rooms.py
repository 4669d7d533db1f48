"""Rooms for ``vmcbraid evolve``: a distribution drawn afresh per generation with common random
numbers, mean / worst / CVaR, held-out rooms the search never sees and their report (summary,
console, figure), the shaping term, and batched tasks on every executor."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from vmcbraid.cli import main
from vmcbraid.evolve.config import load_evolve_config, parse_evolve_config
from vmcbraid.evolve.executors import DaskExecutor, PoolExecutor, SerialExecutor
from vmcbraid.evolve.objectives import SHAPING
from vmcbraid.evolve.problem import HELDOUT, TRAINING, Batch, Problem, aggregate, evaluate, evaluate_batch, room_seeds
from vmcbraid.evolve.run import run_search
from vmcbraid.model import ConfigError

ROOT = Path(__file__).resolve().parents[1]
SHELF = ROOT / "examples" / "scenarios" / "shelf.toml"
WINTER = ROOT / "examples" / "scenarios" / "window-winter.toml"


def rooms_config(tmp_path: Path, extra_variants: str = "", extra: str = "", generations: int = 3) -> Path:
    p = tmp_path / "rooms.toml"
    p.write_text(f'''format = "vmcbraid.evolve"
version = 1
name = "rooms"
seed = 5
environment = "{SHELF}"
[evaluation]
budget = 5
[objective]
weights = {{ reach = 1.0 }}
target = [2.4, 0.0, 2.0]
{extra}
[variants]
count = 2
draw = "generation"
heldout = 4
{extra_variants}
[[variants.lamp]]
id = "window"
position = [[1.7, 2.3], "keep", [2.3, 2.9]]
intensity = [0.8, 1.2]
[optimiser]
generations = {generations}
population = 5
[optimiser.fixed]
alpha = 0.9
''')
    return p


class Recording:
    """An executor that records every batch it is given (and runs it in this process)."""

    def __init__(self, problem: Problem) -> None:
        self.inner = SerialExecutor(problem)
        self.workers, self.description = 1, "recording"
        self.batches: list[Batch] = []

    def map(self, batch: Batch):
        self.batches.append(batch)
        return self.inner.map(batch)

    def close(self) -> None:
        pass


def test_held_out_rooms_are_never_used_by_the_search_and_every_generation_has_its_own_rooms(tmp_path):
    cfg = load_evolve_config(rooms_config(tmp_path))
    problem = Problem.from_config(cfg)
    ex = Recording(problem)
    run_search(cfg, tmp_path / "o", ex, progress=False)
    heldout = {r.seed for r in problem.heldout_rooms()}
    assert len(heldout) == 4 and heldout == set(room_seeds(cfg.seed, HELDOUT, 4))
    # the search's batches: generation 0 (the start genome) and 1..3; then the report's two
    search, rep = ex.batches[:4], ex.batches[4:]
    assert [b.generation for b in search] == [0, 1, 2, 3] and len(rep) == 2
    used = {r.seed for b in search for r in b.rooms}
    assert None in used and not (used - {None}) & heldout  # the scenario's own room, drawn rooms, no held-out one
    envs = [r.environment for b in search for r in b.rooms]
    for h in problem.heldout_rooms():
        assert all(h.environment.lamps["window"] != e.lamps["window"] for e in envs)
    # common random numbers inside a generation: one batch (so one set of rooms) per generation,
    # every candidate and the best so far in it; rooms drawn afresh between generations
    assert [len(b.genomes) for b in search] == [1, 6, 6, 6]
    drawn = [tuple(r.seed for r in b.rooms[1:]) for b in search]
    assert len(set(drawn)) == 4 and all(len(d) == 2 for d in drawn)
    assert drawn[2] == tuple(room_seeds(cfg.seed, TRAINING, 2, 2))
    # rooms.csv says which rooms each generation used; the held-out ones are reported apart
    rooms = pd.read_csv(tmp_path / "o" / "rooms.csv", dtype={"seed": "Int64"})  # 63-bit seeds: exact
    assert set(rooms["generation"]) == {0, 1, 2, 3} and len(rooms) == 12
    assert {int(x) for x in rooms["seed"].dropna()} == used - {None}
    summary = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert {r["seed"] for r in summary["report"]["rooms"]["heldout"]} == heldout
    assert rep[1].rooms == problem.heldout_rooms() and rep[0].rooms == problem.training_rooms(3)
    # the best so far was judged again in each generation's rooms (index -1)
    ev = pd.read_csv(tmp_path / "o" / "evaluations.csv")
    assert list(ev[ev["index"] == -1]["generation"]) == [1, 2, 3]


@pytest.mark.slow
def test_report_in_summary_console_and_figure(tmp_path, capsys):
    cfg_path = rooms_config(tmp_path, generations=2)
    out = tmp_path / "o"
    assert main(["evolve", "run", str(cfg_path), "--out", str(out), "--workers", "1", "--no-progress"]) == 0
    text = capsys.readouterr().out
    assert "held-out rooms: 4, never used by the search" in text
    assert "reach = distance from the nearest tip to the target (reach, m, lower is better)" in text
    assert "held-out (4)" in text and "training (3)" in text
    rep = json.loads((out / "summary.json").read_text())["report"]
    assert rep["genomes"] == ["paper", "best"]
    for which, n in (("training", 3), ("heldout", 4)):
        for g in ("paper", "best"):
            r = rep[which][g]
            assert len(r["per_room"]) == n and r["spread"]["n"] == n
            assert r["spread"]["min"] <= r["fitness"] <= r["spread"]["max"]  # the mean of the rooms
            assert r["objectives"]["reach"]["mean"] == pytest.approx(-r["fitness"])
    # the paper genome judged like any other: the same number as evaluating it directly
    problem = Problem.from_config(load_evolve_config(cfg_path))
    from vmcbraid.model import Genome

    direct = evaluate(problem, Genome.PAPER.to_dict(), problem.heldout_rooms())
    assert rep["heldout"]["paper"]["per_room"] == direct.per_room
    assert main(["plot", "evolution", str(out), "-o", str(tmp_path / "e.png")]) == 0
    assert (tmp_path / "e.png").stat().st_size > 20000


def test_mean_worst_and_cvar():
    v = [-3.0, -1.0, -2.0, -0.5]
    assert aggregate(v, "mean") == pytest.approx(-1.625)
    assert aggregate(v, "worst") == -3.0
    assert aggregate(v, "cvar", 0.25) == -3.0 and aggregate(v, "cvar", 0.5) == pytest.approx(-2.5)
    assert aggregate(v, "cvar", 1.0) == aggregate(v, "mean")
    assert aggregate(v, "cvar", 0.3) == pytest.approx(-2.5)  # ⌈0.3·4⌉ = 2 rooms


def test_cvar_config_and_the_fitness_it_gives(tmp_path):
    cfg = load_evolve_config(rooms_config(tmp_path, 'aggregate = "cvar"\ncvar = 0.5'))
    assert cfg.rooms.aggregate == "cvar" and cfg.rooms.cvar == 0.5
    problem = Problem.from_config(cfg)
    paper = {k: v for k, v in cfg.start.to_dict().items() if k in cfg.searched}
    odd = {**paper, "omega_lambda": -0.4, "omega_phi": -0.25, "beta": 3.3}
    r = evaluate(problem, odd, generation=1)
    assert len(r.per_room) == 3 and r.fitness == pytest.approx(float(np.mean(sorted(r.per_room)[:2])))


@pytest.mark.parametrize(
    "variants, key, message",
    [
        ('aggregate = "mean"\ncvar = 0.5', "variants.cvar", 'aggregate = "cvar"'),
        ('aggregate = "median"', "variants.aggregate", "expected one of 'mean', 'worst', 'cvar'"),
        ('draw = "always"', "variants.draw", "expected one of 'once', 'generation'"),
        ("sun_days = [-10, 10]", "variants.sun_days", "has no [environment.sun]"),
        ("link_noise = [0.0, 0.9]", "variants.link_noise", "in [0, 0.5]"),
        ("own = false\ncount = 0", "variants.own", "no training room"),
        ("# heldout", "variants.heldout", "expected an integer in [0, 1000]"),
    ],
)
def test_bad_room_settings_are_located(tmp_path, variants, key, message):
    p = rooms_config(tmp_path, variants)
    text = p.read_text()
    if "draw" in variants:
        text = text.replace('draw = "generation"\n', "")
    if "count = 0" in variants:
        text = text.replace("count = 2\n", "")
    p.write_text(text.replace("heldout = 4", "heldout = -1") if variants == "# heldout" else text)
    with pytest.raises(ConfigError) as e:
        load_evolve_config(p)
    assert e.value.key == key and message in str(e.value) and e.value.line is not None


def test_room_light_sun_date_and_link_noise_vary_per_room(tmp_path):
    p = tmp_path / "sun.toml"
    p.write_text(f'''format = "vmcbraid.evolve"
version = 1
environment = "{WINTER}"
[evaluation]
budget = 3
[objective]
weights = {{ light = 1.0 }}
[variants]
count = 3
draw = "generation"
ambient = [0.0, 0.2]
sun_days = [-20, 20]
link_noise = [0.001, 0.01]
[optimiser]
generations = 1
''')
    cfg = load_evolve_config(p)
    problem = Problem.from_config(cfg)
    rooms = problem.training_rooms(1)[1:]
    assert len({r.environment.ambient for r in rooms}) == 3 and all(0 <= r.environment.ambient <= 0.2 for r in rooms)
    base = cfg.scenario.environment.sun.date
    assert all(abs((r.environment.sun.date - base).days) <= 20 for r in rooms)
    assert len({r.environment.sun.date for r in rooms}) > 1
    assert all(0.001 <= r.link_noise <= 0.01 for r in rooms)
    assert problem.training_rooms(1) == problem.training_rooms(1)  # drawn from seeds: the same again
    assert cfg.scenario.environment.ambient == load_evolve_config(p).scenario.environment.ambient  # never changed


def test_shaping_moves_the_search_and_leaves_the_reported_fitness_plain(tmp_path):
    shaped = load_evolve_config(
        rooms_config(tmp_path, extra='[objective.shaping]\nterm = "front"\nweight = 0.5', generations=2)
    )
    plain = dataclasses.replace(shaped, shaping=None, shaping_weight=0.0)
    values = {k: v for k, v in shaped.start.to_dict().items() if k in shaped.searched}
    a = evaluate(Problem.from_config(shaped), values, generation=1)
    b = evaluate(Problem.from_config(plain), values, generation=1)
    assert a.fitness == b.fitness == b.search and a.per_room == b.per_room
    assert a.search < a.fitness  # the front's distance, weighted 0.5, is subtracted
    # the front term between discrete decisions: a small change of the genome moves it,
    # while the plain fitness stays on its plateau
    near = {**values, "omega_phi": values["omega_phi"] + 0.01}
    c = evaluate(Problem.from_config(shaped), near, generation=1)
    assert c.fitness == a.fitness and c.search != a.search
    # the term itself: a tip's share of the resource weighs its distance
    from vmcbraid.model import Structure
    from vmcbraid.twin.world import Placement, World

    st = Structure()
    st.add_module("RPN1", "L0")
    w = World()
    w.place(Placement("RPN1", "L0"))
    tips = {str(p): w.leaf_frame(p.module, p.leaf)[0] for p in st.free_leaves()}
    front = SHAPING["front"].function
    d = {p: float(np.linalg.norm(np.asarray(t) - [2.4, 0, 2.0])) for p, t in tips.items()}
    assert front(st, w, {"RPN1-1": 1.0, "RPN1-2": 0.0}, (2.4, 0, 2.0)) == pytest.approx(d["RPN1-1"])
    assert front(st, w, {"RPN1-1": 0.5, "RPN1-2": 0.5}, (2.4, 0, 2.0)) == pytest.approx(np.mean(list(d.values())))
    assert SHAPING["margin"].function(st, w, {"RPN1-1": 0.8, "RPN1-2": 0.2}, None) == pytest.approx(0.6)
    # a run with shaping reports plain fitness values
    _, info = run_search(shaped, tmp_path / "o", SerialExecutor(Problem.from_config(shaped)), progress=False)
    ev = pd.read_csv(tmp_path / "o" / "evaluations.csv")
    assert info["shaping"] == {"term": "front", "weight": 0.5}
    assert info["best"]["fitness"] == pytest.approx(-info["best"]["objectives"]["reach"])
    assert (ev["fitness"] <= 0).all()


def test_shaping_needs_its_target_and_a_known_term(tmp_path):
    text = rooms_config(tmp_path).read_text()
    for extra, key, msg in (
        ('[objective.shaping]\nterm = "wiggle"\nweight = 1', "objective.shaping.term", "expected one of 'front'"),
        ('[objective.shaping]\nterm = "front"\nweight = 0', "objective.shaping.weight", "out of range"),
    ):
        with pytest.raises(ConfigError) as e:
            parse_evolve_config(text.replace("[variants]", extra + "\n[variants]"), "x.toml")
        assert e.value.key == key and msg in str(e.value)
    no_target = text.replace("target = [2.4, 0.0, 2.0]\n", "").replace("reach = 1.0", "height = 1.0")
    with pytest.raises(ConfigError) as e:
        parse_evolve_config(
            no_target.replace("[variants]", '[objective.shaping]\nterm = "front"\nweight = 1\n[variants]'), "x.toml"
        )
    assert e.value.key == "objective.shaping.term" and "needs [objective] target" in str(e.value)


class CountingPool(PoolExecutor):
    """A pool that counts the tasks it submits."""

    submitted = 0

    def _start(self):
        pool = super()._start()
        if not getattr(pool, "_counted", False):
            real = pool.submit

            def submit(fn, *args):
                self.submitted += 1
                return real(fn, *args)

            pool.submit, pool._counted = submit, True  # type: ignore[method-assign]  # counts the submissions
        return pool


@pytest.mark.slow
def test_a_batch_is_sent_as_few_tasks_and_gives_the_same_values_everywhere(tmp_path, dask_client, monkeypatch):
    cfg = load_evolve_config(rooms_config(tmp_path))
    problem = Problem.from_config(cfg)
    rng = np.random.default_rng(3)
    genomes = tuple({k: float(rng.uniform(*cfg.bounds[k])) for k in cfg.searched} for _ in range(9))
    batch = Batch(genomes, problem.training_rooms(2), 2)
    parts = batch.split(4)
    assert [len(p.genomes) for p in parts] == [2, 2, 3, 2]
    assert tuple(g for p in parts for g in p.genomes) == genomes and all(p.rooms == batch.rooms for p in parts)
    assert len(batch.split(50)) == 9
    want = [(e.fitness, e.per_room, e.ports) for e in evaluate_batch(problem, batch)]
    # the batch's growths are stepped together, sharing their rooms' worlds: each genome as it grows alone
    alone = [evaluate(problem, g, batch.rooms, batch.generation) for g in genomes]
    assert want == [(e.fitness, e.per_room, e.ports) for e in alone]
    assert len({tuple(e.ports) for e in alone}) > 1 and all(e.error is None for e in alone)
    pool = CountingPool(problem, 2)
    try:
        got_pool = [(e.fitness, e.per_room, e.ports) for e in pool.map(batch)]
    finally:
        pool.close()
    assert pool.submitted == 4  # 2 workers x 2 tasks, each a batch of 2-3 genomes x 3 rooms
    submitted = []
    real_submit = dask_client.submit

    def counting(*args, **kwargs):
        submitted.append(args[2])
        return real_submit(*args, **kwargs)

    monkeypatch.setattr(dask_client, "submit", counting)
    dask = DaskExecutor(problem, dask_client)
    try:
        got_dask = [(e.fitness, e.per_room, e.ports) for e in dask.map(batch)]
    finally:
        dask.close()
    assert len(submitted) == 4 and all(isinstance(b, Batch) and b.rooms == batch.rooms for b in submitted)
    assert got_pool == want and got_dask == want


def test_the_shipped_robust_winner_beats_the_plain_winner_on_held_out_rooms():
    """The winners the shipped examples found (examples/results, from the runs docs/evolve.md
    names) grown in reach-robust's 12 held-out rooms, which neither search saw."""
    from vmcbraid.evolve.builtin import resolve_config
    from vmcbraid.files import load_genome
    from vmcbraid.model import Genome

    cfg = load_evolve_config(resolve_config("reach-robust"))
    problem = Problem.from_config(cfg)
    rooms = problem.heldout_rooms()
    assert len(rooms) == 12 and not {r.seed for r in rooms} & {
        s for g in range(cfg.generations + 1) for s in room_seeds(cfg.seed, TRAINING, cfg.rooms.count, g)
    }
    results = {}
    for name in ("reach", "reach-robust"):
        genome = load_genome(ROOT / "examples" / "results" / name / "best-genome.toml")
        results[name] = evaluate(problem, genome.to_dict(), rooms)
    paper = evaluate(problem, Genome.PAPER.to_dict(), rooms)
    robust, plain = results["reach-robust"], results["reach"]
    # the config's own score (CVaR 0.5: the mean of the worst six rooms), and the mean and worst distance
    assert robust.fitness > plain.fitness > paper.fitness
    assert np.mean(robust.values["reach"]) < np.mean(plain.values["reach"])
    assert max(robust.values["reach"]) < max(plain.values["reach"])
