"""Where the poses come from, said one way by the export and the 3D view; the shipped example
shows a real pose; every estimated pose carries its uncertainty and an ill-conditioned one is
flagged in the API, the view and the export."""

from __future__ import annotations

import csv
import json
import subprocess
from pathlib import Path

import numpy as np

from conftest import ROOT, VMCBRAID
from helpers.sample import leaf_accel
from vmcbraid.model.geometry import LEVEL_GEOMETRY, arm_rotation
from vmcbraid.telemetry.schema import STATION_CSV_COLUMNS
from vmcbraid.views.export import export_scene
from vmcbraid.views.plant3d import figure_dict, legend_text
from vmcbraid.views.poses import ILL_CONDITIONED_M, MEASURED, estimate_poses
from vmcbraid.views.run import load_run
from vmcbraid.views.scene import build_scene

EXAMPLE = ROOT / "examples" / "logs" / "growth-station.csv"


def cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*VMCBRAID, *map(str, args)], capture_output=True, text=True, timeout=120)


def _reads(level: str, up: np.ndarray) -> list[list[float]]:
    """The two leaves' readings of a module whose own frame sees "up" as ``up``."""
    g = np.asarray(up, dtype=float) / np.linalg.norm(up)
    splay = LEVEL_GEOMETRY[level].splay
    return [(arm_rotation(leaf, splay).T @ g).tolist() for leaf in (1, 2)]


def test_the_shipped_example_shows_a_measured_pose_without_warnings(tmp_path):
    p = cli("export", EXAMPLE, "--at", "end", "-o", tmp_path / "plant.json")
    assert p.returncode == 0, p.stderr
    lines = p.stdout.splitlines()
    assert lines[-1] == "poses from the accelerometers (heading from the design)", p.stdout
    assert "⚠" not in p.stdout and "note:" not in p.stdout
    run = load_run(EXAMPLE)
    scene = run.scene(run.end, "sensors")
    assert [m.pose for m in scene.modules] == [MEASURED] * 5 and scene.flagged == []
    # the 3D view's caption says it as the export does
    assert legend_text(scene).endswith(" · " + lines[-1])
    for m in scene.modules:
        assert m.uncertainty is not None and 0.0 < m.uncertainty < ILL_CONDITIONED_M, (m.id, m.uncertainty)
        assert m.pose_text.startswith("from both accelerometers, tips ± ")
    # a real pose: not the flat design layout, every stem within 30° of vertical
    assert np.ptp(scene.tips()[:, :, 1]) > 0.5
    assert all(scene.R[i, 2, 2] > np.cos(np.radians(30)) for i in range(5))
    nodes = json.loads((tmp_path / "plant.json").read_text())["nodes"]
    roots = [n for n in nodes if n["kind"] == "root"]
    assert all(n["ill_conditioned"] is False and 0 < n["uncertainty"] < ILL_CONDITIONED_M for n in roots)


def test_a_log_without_accelerometers_gives_a_stated_flat_layout(tmp_path):
    rows = list(csv.DictReader(EXAMPLE.open()))
    accel = [c for c in STATION_CSV_COLUMNS if c.startswith("accel_")]
    assert len(accel) == 6
    for r in rows:  # accelerometers that read nothing (zero is no gravity at rest)
        for c in accel:
            r[c] = "0"
    log = tmp_path / "no-accel.csv"
    with log.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    p = cli("export", log, "--at", "end", "-o", tmp_path / "plant.glb")
    assert p.returncode == 0, p.stderr
    said = p.stdout.splitlines()[-1]
    assert said.startswith("no usable accelerometer reading: a flat design layout"), p.stdout
    assert "poses from the accelerometers" not in p.stdout  # never both
    run = load_run(log)
    scene = run.scene(run.end, "sensors")
    assert legend_text(scene).endswith(" · " + said)
    assert np.allclose(scene.tips()[:, :, 1], 0.0)  # flat: everything in the x-z plane


def test_an_ill_conditioned_pose_is_flagged_although_its_leaves_agree():
    # RPN2 stands on RPN1's leaf 1; its design "up" (continuing the arm) in its own frame
    gd = arm_rotation(1, LEVEL_GEOMETRY["L0"].splay).T @ np.array([0.0, 0.0, 1.0])
    hanging = np.array([gd[0], gd[1], -gd[2]])  # measured upside down: the lean's axis is ill-defined
    leaned = np.array([gd[0] + 0.3, 0.1, gd[2]])  # a lean of about 20°: well defined
    out = {}
    for name, up in (("hanging", hanging), ("leaned", leaned)):
        est = estimate_poses(
            {"RPN2": ["RPN1-1"]},
            {"RPN1": _reads("L0", np.array([0.0, 0.0, 1.0])), "RPN2": _reads("L1", up)},
            {"RPN1": "L0", "RPN2": "L1"},
            modules=["RPN1", "RPN2"],
        )
        assert list(est.status) == [MEASURED, MEASURED]  # the two leaves agree exactly
        assert np.nanmax(est.disagreement) < 1e-6
        out[name] = est
    h, ok = out["hanging"], out["leaned"]
    assert h.uncertainty[1] > ILL_CONDITIONED_M and h.ill_conditioned()[1] and h.flagged() == ["RPN2"]
    assert ok.uncertainty[1] < 0.03 and not ok.ill_conditioned().any() and ok.flagged() == []
    # the same readings, the same figure
    again = estimate_poses(
        {"RPN2": ["RPN1-1"]},
        {"RPN1": _reads("L0", np.array([0.0, 0.0, 1.0])), "RPN2": _reads("L1", hanging)},
        {"RPN1": "L0", "RPN2": "L1"},
        modules=["RPN1", "RPN2"],
    )
    assert list(again.uncertainty) == list(h.uncertainty)
    # without the uncertainty: not estimated (NaN), nothing flagged for it
    bare = estimate_poses(
        {"RPN2": ["RPN1-1"]},
        {"RPN1": _reads("L0", np.array([0.0, 0.0, 1.0])), "RPN2": _reads("L1", hanging)},
        {"RPN1": "L0", "RPN2": "L1"},
        modules=["RPN1", "RPN2"],
        uncertainty=False,
    )
    assert np.isnan(bare.uncertainty).all() and bare.flagged() == []


def test_the_view_and_the_export_flag_an_ill_conditioned_pose(tmp_path: Path):
    run = load_run(EXAMPLE)
    t = run.end
    base = run.scene(t, "sensors")
    # RPN2 on RPN1-1 measured upside down against its design (RPN1 as its own readings say)
    g_root = np.array(leaf_accel("L0", 0.83)[0])
    g_root = arm_rotation(1, LEVEL_GEOMETRY["L0"].splay) @ g_root  # RPN1's "up" in its own frame
    gd = arm_rotation(1, LEVEL_GEOMETRY["L0"].splay).T @ g_root
    hanging = np.array([gd[0], gd[1], -gd[2]])
    snap = run.snapshot(t)
    scene = build_scene(
        snap,
        poses="sensors",
        history=lambda mod: run.records_until(mod, t),
        accel={"RPN2": _reads("L1", hanging)},
        time=t,
        start=base.start,
    )
    m = {v.id: v for v in scene.modules}
    assert m["RPN2"].ill_conditioned and m["RPN2"].flagged and "ill-conditioned" in m["RPN2"].pose_text
    assert not m["RPN1"].flagged
    said = scene.poses_text()
    assert said.startswith("poses from the accelerometers") and "⚠ RPN2: from both accelerometers, tips ± " in said
    fig = figure_dict(scene)
    labels = [a["text"] for a in fig["layout"]["scene"]["annotations"]]
    assert any(lb.startswith("⚠ RPN2: ") and lb.endswith(": ill-conditioned") for lb in labels), labels
    export_scene(scene, tmp_path / "plant.json")
    node = next(n for n in json.loads((tmp_path / "plant.json").read_text())["nodes"] if n["id"] == "RPN2")
    assert node["ill_conditioned"] is True and node["flagged"] is True and node["uncertainty"] > ILL_CONDITIONED_M
