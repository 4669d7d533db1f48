"""Explain a winner (``vmcbraid evolve explain DIR``): what it is, which parameters matter,
what it grows.

For the best genome of a run beside the paper's:

* the two genomes, parameter by parameter;
* a one-at-a-time sensitivity on the run's **held-out rooms**: each searched parameter set to
  the paper's value with every other at the winner's (how much of the winner's advantage that
  one parameter carries), and each swept over ``points`` values across its search bounds;
* the plant each grows in the scenario's own room, drawn in 2D (the x–z plane, a tube's width
  its vessel, its colour its resource) and exported to glTF (:mod:`vmcbraid.views.export`),
  with the room's lamps and shades.

Everything runs through the run's own evaluator and executor: the numbers are those the
run's report would give.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..model import Genome, solve
from ..twin.grow import Growth
from .config import EvolveConfig
from .executors import Executor
from .objectives import OBJECTIVES
from .problem import Batch, Problem, Room, aggregate, grow_in_room, spread


@dataclass(slots=True)
class Sensitivity:
    """One parameter's effect on the held-out fitness.

    Attributes:
        name: the parameter.
        winner, paper: its value in each genome.
        swapped: the held-out fitness of the winner with this one parameter at the paper's value.
        sweep: ``(value, held-out fitness)`` across the search bounds (the rest at the winner's).
    """

    name: str
    winner: float
    paper: float
    swapped: float | None
    sweep: list[tuple[float, float | None]]


def _heldout_fitness(cfg: EvolveConfig, r: Any) -> float | None:
    return None if r.failed else aggregate(r.per_room, cfg.rooms.aggregate, cfg.rooms.cvar)


def sensitivity(
    cfg: EvolveConfig, winner: Genome, executor: Executor, points: int = 5
) -> tuple[dict[str, Any], list[Sensitivity]]:
    """The winner's and the paper's held-out fitness, and each searched parameter's effect."""
    problem = Problem.from_config(cfg)
    rooms = problem.heldout_rooms() or problem.training_rooms(0)
    base = winner.to_dict()
    paper = Genome.PAPER.to_dict()
    genomes: list[dict[str, float]] = [base, paper]
    plan: list[tuple[str, str, float]] = []
    for k in cfg.searched:
        genomes.append({**base, k: paper[k]})
        plan.append((k, "swapped", paper[k]))
        lo, hi = cfg.bounds[k]
        for v in np.linspace(lo, hi, points):
            genomes.append({**base, k: float(v)})
            plan.append((k, "sweep", float(v)))
    res = executor.map(Batch(tuple(genomes), rooms, 0))
    head = {
        "rooms": [r.to_json() for r in rooms],
        "which": "held-out" if problem.heldout_rooms() else "training (the config has no held-out rooms)",
        "winner": _judged(cfg, res[0]),
        "paper": _judged(cfg, res[1]),
    }
    out = {k: Sensitivity(k, base[k], paper[k], None, []) for k in cfg.searched}
    for (k, what, v), r in zip(plan, res[2:]):
        f = _heldout_fitness(cfg, r)
        if what == "swapped":
            out[k].swapped = f
        else:
            out[k].sweep.append((v, f))
    return head, list(out.values())


def _judged(cfg: EvolveConfig, r: Any) -> dict[str, Any]:
    if r.failed:
        return {"fitness": None, "error": r.error}
    return {
        "fitness": _heldout_fitness(cfg, r),
        "spread": spread(r.per_room),
        "objectives": {n: spread(v) for n, v in r.values.items() if n in cfg.weights},
    }


def grown(cfg: EvolveConfig, genome: Genome) -> Growth:
    """The plant ``genome`` grows in the scenario's own room (the fast evaluator)."""
    problem = Problem.from_config(cfg)
    return grow_in_room(problem, genome, Room("scenario", None, cfg.scenario.environment))


def scene_of(cfg: EvolveConfig, genome: Genome, growth: Growth) -> Any:
    """The grown plant as a :class:`~vmcbraid.views.scene.Scene`: poses from its world, R and
    V from the steady state of its structure, the room's lamps and shades."""
    from ..views.scene import ModuleView, Scene

    sol = solve(growth.structure, genome, cfg.scenario.constants)
    poses = growth.world.poses()
    ids = [m.id for m in growth.structure]
    mods = [
        ModuleView(
            id=m,
            level=growth.levels[m],
            R=sol.R.get(m),
            R_out=[sol.R_port.get(f"{m}-1"), sol.R_port.get(f"{m}-2")],
            V=[sol.V.get(f"{m}-1"), sol.V.get(f"{m}-2")],
        )
        for m in ids
    ]
    env = growth.world.environment
    return Scene(
        time=growth.time,
        start=0.0,
        modules=mods,
        origin=np.array([poses[m].origin for m in ids]).reshape(-1, 3),
        R=np.array([poses[m].R for m in ids]).reshape(-1, 3, 3),
        parents={m.id: [str(p) for p in m.parents] for m in growth.structure},
        ranking=sol.ranking,
        lamps=tuple(env.lamps.values()),
        shades=tuple(env.shades.values()),
        sun=env.sun,
    )


def explain(cfg: EvolveConfig, winner: Genome, executor: Executor, out: Path, points: int = 5) -> dict[str, Any]:
    """Write ``explain.json``, ``sensitivity.csv``, ``explain.png``, ``best.glb`` and
    ``paper.glb`` into ``out``; return what explain.json holds."""
    from ..files import atomic_write_text
    from ..views.export import export_scene

    out.mkdir(parents=True, exist_ok=True)
    head, sens = sensitivity(cfg, winner, executor, points)
    plants = {}
    for name, genome in (("paper", Genome.PAPER), ("best", winner)):
        g = grown(cfg, genome)
        scene = scene_of(cfg, genome, g)
        export_scene(scene, out / f"{name}.glb", environment=True)
        plants[name] = (g, scene)
    base = head["winner"]["fitness"]
    info = {
        "format": "vmcbraid.evolve-explain",
        "version": 1,
        "config": cfg.source,
        "name": cfg.name,
        "weights": cfg.weights,
        "aggregate": cfg.rooms.aggregate,
        "rooms": head["which"],
        "genomes": {"best": winner.to_dict(), "paper": Genome.PAPER.to_dict()},
        "fitness": {"best": head["winner"], "paper": head["paper"]},
        "sensitivity": [
            {
                "parameter": s.name,
                "best": s.winner,
                "paper": s.paper,
                "fitness_with_paper_value": s.swapped,
                "change": None if s.swapped is None or base is None else s.swapped - base,
                "sweep": [{"value": v, "fitness": f} for v, f in s.sweep],
            }
            for s in sens
        ],
        "plants": {
            name: {
                "ports": g.ports,
                "modules": len(g.structure),
                "tips": [list(map(float, t)) for t in _tips(g)],
                "file": f"{name}.glb",
            }
            for name, (g, _) in plants.items()
        },
        "heldout_rooms": head["rooms"],
    }
    rows = ["parameter,value,heldout_fitness,kind"]
    for s in sens:
        rows.append(f"{s.name},{s.paper!r},{'' if s.swapped is None else repr(s.swapped)},paper value")
        rows.extend(f"{s.name},{v!r},{'' if f is None else repr(f)},sweep" for v, f in s.sweep)
    atomic_write_text(out / "sensitivity.csv", "\n".join(rows) + "\n")
    atomic_write_text(out / "explain.json", json.dumps(info, indent=2) + "\n")
    fig = explain_figure(cfg, info, {k: v[1] for k, v in plants.items()})
    fig.savefig(out / "explain.png", dpi=150)
    # matplotlib (the evolve extra, slow to import) only when a figure is drawn
    import matplotlib.pyplot as plt

    plt.close(fig)
    return info


def _tips(g: Growth) -> np.ndarray:
    from .objectives import tips

    return tips(g.structure, g.world)


def explain_figure(cfg: EvolveConfig, info: dict[str, Any], scenes: dict[str, Any]) -> Any:
    """Top: the two plants in the x–z plane (the room's lamps and shades, the target). Below:
    what setting each parameter to the paper's value does to the winner's held-out fitness,
    and each parameter swept across its bounds."""
    # matplotlib (the evolve extra, slow to import) only when a figure is drawn
    import matplotlib

    matplotlib.use("Agg", force=False)
    # matplotlib (the evolve extra, slow to import) only when a figure is drawn
    import matplotlib.pyplot as plt
    from matplotlib import colormaps

    from .objectives import quantity
    from .plot import formula

    sens = info["sensitivity"]
    n = len(sens)
    cols = 4
    rows = (n + cols - 1) // cols
    fig = plt.figure(figsize=(11, 5.2 + 1.9 * rows + 2.6), layout="constrained")
    grid = fig.add_gridspec(2 + rows, cols, height_ratios=[4.2, 2.4] + [1.7] * rows)
    cmap = colormaps["viridis"]
    lo = np.array([np.inf, np.inf])
    hi = -lo
    axes = []
    single = next(iter(cfg.weights)) if len(cfg.weights) == 1 else None
    for k, name in enumerate(("paper", "best")):
        ax = fig.add_subplot(grid[0, 2 * k : 2 * k + 2])
        axes.append(ax)
        sc = scenes[name]
        seg = sc.segments()
        for a, b, r, R in zip(seg["a"], seg["b"], seg["radius"], seg["R"]):
            colour = cmap(float(np.clip(R, 0, 1))) if np.isfinite(R) else "0.7"
            ax.plot([a[0], b[0]], [a[2], b[2]], color=colour, lw=max(0.6, 120 * r), solid_capstyle="round")
        pts = np.concatenate([seg["a"], seg["b"]])[:, [0, 2]] if len(seg["a"]) else np.zeros((1, 2))
        for lamp in sc.lamps:
            ax.plot([lamp.position[0]], [lamp.position[2]], "o", color="gold", mec="k", ms=10)
            ax.annotate(
                f"lamp {lamp.id}",
                (lamp.position[0], lamp.position[2]),
                fontsize=7,
                xytext=(5, 5),
                textcoords="offset points",
            )
            pts = np.vstack([pts, [lamp.position[0], lamp.position[2]]])
        for shade in sc.shades:
            cx, _, cz = shade.center
            nx, _, nz = shade.normal
            half = shade.size[0] / 2
            dx, dz = (-nz, nx) if abs(nx) + abs(nz) > 1e-9 else (1.0, 0.0)
            norm = float(np.hypot(dx, dz)) or 1.0
            ax.plot(
                [cx - half * dx / norm, cx + half * dx / norm],
                [cz - half * dz / norm, cz + half * dz / norm],
                color="0.3",
                lw=3,
            )
            ax.annotate(
                f"shade {shade.id}", (cx, cz), fontsize=7, xytext=(0, -11), textcoords="offset points", ha="center"
            )
            pts = np.vstack(
                [pts, [cx - half * dx / norm, cz - half * dz / norm], [cx + half * dx / norm, cz + half * dz / norm]]
            )
        if cfg.target is not None:
            ax.plot([cfg.target[0]], [cfg.target[2]], "x", color="red", ms=11, mew=2.5)
            ax.annotate(
                "target",
                (cfg.target[0], cfg.target[2]),
                fontsize=7,
                color="red",
                xytext=(5, -10),
                textcoords="offset points",
            )
            pts = np.vstack([pts, [cfg.target[0], cfg.target[2]]])
        lo, hi = np.minimum(lo, pts.min(axis=0)), np.maximum(hi, pts.max(axis=0))
        f = info["fitness"]["best" if name == "best" else "paper"]
        obj = (f.get("objectives") or {}).get(single) if single else None
        what = (
            f"held-out {single} {obj['mean']:.3g} ± {obj['sd']:.2g} {OBJECTIVES[single].unit}"
            if single and obj and obj.get("mean") is not None
            else f"held-out fitness {f.get('fitness')}"
        )
        ax.set_title(f"{name} genome in the scenario's room, {len(sc.modules)} modules\n{what}", loc="left", fontsize=9)
        ax.set_xlabel("x (m)")
        ax.set_ylabel("z, height (m)")
    pad = 0.3
    for ax in axes:
        ax.set_xlim(lo[0] - pad, hi[0] + pad)
        ax.set_ylim(min(0.0, lo[1]) - 0.1, hi[1] + pad)
        ax.set_aspect("equal", adjustable="box")
        ax.grid(alpha=0.3)
    sm = plt.cm.ScalarMappable(cmap=cmap, norm=matplotlib.colors.Normalize(0, 1))
    fig.colorbar(sm, ax=axes, label="resource R (0..1); tube width: vessel V", shrink=0.8)
    bx = fig.add_subplot(grid[1, :])
    names = [s["parameter"] for s in sens]
    change = [s["change"] if s["change"] is not None else np.nan for s in sens]
    bx.bar(names, change, color=["C3" if (c or 0) < 0 else "C2" for c in change])
    bx.axhline(0, color="k", lw=0.8)
    bx.set_ylabel("change of held-out\nfitness", fontsize=8)
    bx.set_title(
        f"one at a time: the winner with one parameter at the paper's value (fitness = {formula(cfg.weights)}, "
        f"{info['aggregate']} over the {len(info['heldout_rooms'])} held-out rooms, higher is better; below 0: "
        "the winner's value of it matters)",
        loc="left",
        fontsize=8,
    )
    bx.tick_params(labelsize=8)
    bx.grid(alpha=0.3, axis="y")
    for i, s in enumerate(sens):
        a = fig.add_subplot(grid[2 + i // cols, i % cols])
        xs = [p["value"] for p in s["sweep"]]
        ys = [np.nan if p["fitness"] is None else p["fitness"] for p in s["sweep"]]
        a.plot(xs, ys, "-o", ms=3, color="C0")
        a.axvline(s["best"], color="C3", lw=1.2, label="best")
        a.axvline(s["paper"], color="0.4", ls="--", lw=1.0, label="paper")
        a.set_title(s["parameter"], fontsize=8, loc="left")
        a.tick_params(labelsize=7)
        a.grid(alpha=0.3)
        if i == 0:
            a.legend(fontsize=6)
            a.set_ylabel("held-out fitness", fontsize=7)
    fig.suptitle(
        f"{info['name']}: why the winner wins" + (f" — {quantity(single)}" if single else ""),
        x=0.01,
        ha="left",
        fontsize=10,
    )
    return fig
