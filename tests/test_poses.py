"""Poses from the modules' own accelerometers (vmcbraid.views.poses), checked against the
twin, where the true poses are known: noise-free geometry, real twin runs with sensor
noise, failed accelerometers and nonsense readings."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vmcbraid.model.geometry import LEVEL_GEOMETRY, Placement
from vmcbraid.twin.engine import Twin
from vmcbraid.twin.scenario import parse_scenario
from vmcbraid.twin.world import Environment, World
from vmcbraid.views.logs import LogEntry
from vmcbraid.views.poses import DESIGN, DISAGREE, MEASURED, ONE_LEAF, depth_order, estimate_poses, lean_between
from vmcbraid.views.run import Run

TOLERANCE_PER_METRE = 0.03
"""The documented accuracy (docs/dashboard.md): every tip within 3 cm per metre of tube path
from the floor, with the twin's accelerometer noise (0.01 g per axis) averaged over the
latest readings, for leans up to 120° without a twist."""


def random_world(rng: np.random.Generator, n: int, max_lean: float = 120.0) -> tuple[World, list[str], dict, dict]:
    w = World(Environment())
    w.place(Placement("M0", "L0", lean=rng.uniform(0, 30), lean_azimuth=rng.uniform(-180, 180)))
    ids, parents, levels = ["M0"], {"M0": []}, {"M0": "L0"}
    free = [("M0", 1), ("M0", 2)]
    for k in range(1, n):
        pm, leaf = free.pop(int(rng.integers(len(free))))
        lv = "L1" if levels[pm] == "L0" else "L2"
        m = f"M{k}"
        w.place(Placement(m, lv, (pm, leaf), lean=rng.uniform(0, max_lean), lean_azimuth=rng.uniform(-180, 180)))
        ids.append(m)
        parents[m] = [f"{pm}-{leaf}"]
        levels[m] = lv
        free += [(m, 1), (m, 2)]
    return w, ids, parents, levels


def path_length(m: str, parents: dict, levels: dict) -> float:
    total = 0.0
    while True:
        g = LEVEL_GEOMETRY[levels[m]]
        total += g.stem + g.arm
        if not parents.get(m):
            return total
        m = parents[m][0].rpartition("-")[0]


def true_tips(w: World, ids: list[str]) -> np.ndarray:
    return np.array([[w.leaf_frame(m, leaf)[0] for leaf in (1, 2)] for m in ids])


def test_noise_free_readings_give_the_true_pose_for_any_lean_up_to_120_degrees():
    rng = np.random.default_rng(11)
    for _ in range(60):
        w, ids, parents, levels = random_world(rng, 9)
        est = estimate_poses(parents, {m: w.up(m).tolist() for m in ids}, levels, modules=ids)
        assert list(est.status) == [MEASURED] * len(ids)
        np.testing.assert_allclose(est.tips(), true_tips(w, ids), atol=1e-9)
        poses = w.poses()
        for i, m in enumerate(ids):
            np.testing.assert_allclose(est.R[i], poses[m].R, atol=1e-9)


def test_lean_between_is_a_lean_that_maps_the_measured_up_onto_the_design():
    rng = np.random.default_rng(3)
    g_m = rng.normal(size=(500, 3))
    g_d = rng.normal(size=(500, 3))
    g_m /= np.linalg.norm(g_m, axis=1, keepdims=True)
    g_d /= np.linalg.norm(g_d, axis=1, keepdims=True)
    L = lean_between(g_m, g_d)
    # a lean: a rotation whose axis lies across the stem (it keeps no part of z fixed but the axis)
    np.testing.assert_allclose(np.einsum("nij,nkj->nik", L, L), np.tile(np.eye(3), (500, 1, 1)), atol=1e-9)
    np.testing.assert_allclose(np.linalg.det(L), 1.0, atol=1e-9)
    axis = np.stack([L[:, 2, 1] - L[:, 1, 2], L[:, 0, 2] - L[:, 2, 0], L[:, 1, 0] - L[:, 0, 1]], axis=1)
    big = np.linalg.norm(axis, axis=1) > 1e-6
    assert np.all(np.abs(axis[big, 2]) < 1e-9 * np.maximum(1.0, np.linalg.norm(axis[big], axis=1)))
    reachable = np.abs(g_m[:, 2]) <= 1.0  # every pair is reachable by some lean
    np.testing.assert_allclose(np.einsum("nij,nj->ni", L, g_m)[reachable], g_d[reachable], atol=1e-9)


def test_the_heading_comes_from_the_design():
    """A root turned about gravity reads the same accelerometers: the estimate stands it
    unturned, as the docs say (the rotation about gravity is the design's)."""
    w = World(Environment())
    w.place(Placement("A", "L0", turn=70.0))
    w.place(Placement("B", "L1", ("A", 1)))
    est = estimate_poses(
        {"B": ["A-1"]}, {m: w.up(m).tolist() for m in "AB"}, {"A": "L0", "B": "L1"}, modules=["A", "B"]
    )
    design = World(Environment())
    design.place(Placement("A", "L0"))
    design.place(Placement("B", "L1", ("A", 1)))
    np.testing.assert_allclose(est.tips(), true_tips(design, ["A", "B"]), atol=1e-9)
    assert not np.allclose(est.tips(), true_tips(w, ["A", "B"]), atol=0.05)


def test_zero_nan_and_out_of_range_readings_fall_back_to_the_design_pose_and_are_flagged():
    w = World(Environment())
    w.place(Placement("A", "L0"))
    w.place(Placement("B", "L1", ("A", 1), lean=90.0, lean_azimuth=90.0))
    w.place(Placement("C", "L2", ("B", 2), lean=45.0))
    up = {m: w.up(m).tolist() for m in "ABC"}
    for bad in ([0.0, 0.0, 0.0], [math.nan, 0.0, 1.0], [0.0, 0.0, 3.0], [0.0, math.inf, 0.0]):
        est = estimate_poses(
            {"B": ["A-1"], "C": ["B-2"]},
            {**up, "B": [bad, bad]},
            {"A": "L0", "B": "L1", "C": "L2"},
            modules=["A", "B", "C"],
        )
        assert list(est.status) == [MEASURED, DESIGN, MEASURED], bad
        assert est.flagged() == ["B"]
        # B stands as designed: continuing A's leaf-1 arm
        design = World(Environment())
        design.place(Placement("A", "L0"))
        design.place(Placement("B", "L1", ("A", 1)))
        np.testing.assert_allclose(est.tips()[1], true_tips(design, ["B"])[0], atol=1e-9)
        # C's own accelerometers still give its true tilt (world "up" in its frame); its heading
        # and base follow B's design pose
        np.testing.assert_allclose(est.R[2][2], w.poses()["C"].R[2], atol=1e-9)
    # one bad leaf: the other one is enough
    est = estimate_poses(
        {"B": ["A-1"], "C": ["B-2"]},
        {**up, "B": [[0.0, 0.0, 0.0], up["B"][1]]},
        {"A": "L0", "B": "L1", "C": "L2"},
        modules=["A", "B", "C"],
    )
    assert list(est.status) == [MEASURED, ONE_LEAF, MEASURED] and est.flagged() == []
    np.testing.assert_allclose(est.tips(), true_tips(w, ["A", "B", "C"]), atol=1e-9)


def test_failed_sensors_are_not_used_and_disagreeing_ones_are_flagged():
    w = World(Environment())
    w.place(Placement("A", "L0", lean=30.0, lean_azimuth=0.0))
    up = w.up("A").tolist()
    est = estimate_poses({}, {"A": up}, {"A": "L0"}, failed={"A": (True, True)}, modules=["A"])
    assert est.status[0] == DESIGN and np.allclose(est.R[0], np.eye(3))
    est = estimate_poses({}, {"A": up}, {"A": "L0"}, failed={"A": (True, False)}, modules=["A"])
    assert est.status[0] == ONE_LEAF and np.allclose(est.R[0], w.poses()["A"].R)
    wrong = [up[0], [-up[1][0], up[1][1], up[1][2]]]  # leaf 2's board turned round: 10°+ apart
    est = estimate_poses({}, {"A": wrong}, {"A": "L0"}, modules=["A"])
    assert est.status[0] == DISAGREE and est.disagreement[0] > 10.0 and est.flagged() == ["A"]


def test_a_connectivity_loop_does_not_hang():
    groups, par = depth_order(np.array([1, 2, 0, -1, 3]))
    seen = np.concatenate(groups)
    assert sorted(seen.tolist()) == [0, 1, 2, 3, 4] and (par < 0).sum() == 2
    est = estimate_poses({"A": ["B-1"], "B": ["A-2"]}, {"A": [[0, 0, 1], [0, 0, 1]], "B": [[0, 0, 1], [0, 0, 1]]})
    assert len(est.ids) == 2 and np.all(np.isfinite(est.origin))


SCENARIO = """
format = "vmcbraid.scenario"
version = 1
duration = 320.0
seed = {seed}
[constants]
wait_min = 0.5
wait_max = 1.5
[sensors]
accel_noise = 0.01
[environment]
ambient = 0.3
[[module]]
id = "RPN1"
level = "L0"
[[module]]
id = "RPN2"
level = "L1"
parent = "RPN1-1"
[[module]]
id = "RPN3"
level = "L1"
parent = "RPN1-2"
[[module]]
id = "RPN4"
level = "L2"
parent = "RPN2-2"
[[module]]
id = "RPN5"
level = "L2"
parent = "RPN3-1"
[[module]]
id = "RPN6"
level = "L2"
parent = "RPN4-1"
[[event]]
at = 60.0
action = "tilt"
module = "RPN3"
lean = 60.0
lean_azimuth = 90.0
[[event]]
at = 120.0
action = "tilt"
module = "RPN4"
lean = 120.0
lean_azimuth = 90.0
[[event]]
at = 180.0
action = "tilt"
module = "RPN5"
lean = 90.0
lean_azimuth = -45.0
[[event]]
at = 240.0
action = "tilt"
module = "RPN1"
lean = 20.0
lean_azimuth = 0.0
"""


def _run(seed: int, fail: dict[str, tuple[bool, bool]] | None = None, fail_at: float = 0.0) -> tuple[Twin, Run]:
    twin = Twin(parse_scenario(SCENARIO.format(seed=seed), "poses.toml"))
    entries: list[LogEntry] = []
    twin.on_record = lambda rec: entries.append(LogEntry(rec.time, rec, None))
    if fail:
        twin.run(until=fail_at)
        for m, (f1, f2) in fail.items():
            # the running node's leaf boards: their accelerometers are the twin's TwinTilt sensors
            leaves = twin.modules[m].node.children
            leaves[0].tilt.failed = f1
            leaves[1].tilt.failed = f2
    twin.run()
    twin.close()
    return twin, Run("poses.toml", entries, twin.world_log)


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_estimated_tips_of_a_twin_run_are_within_the_documented_error(seed):
    """The twin's records (with its accelerometer noise) against the twin's true poses, just
    before every event and at the end: bends of 60°, 120° and 90° sideways, a tilted root."""
    twin, run = _run(seed)
    parents = {m.id: [str(p) for p in m.parents] for m in twin.structure}
    levels = {m.id: m.level for m in twin.structure}
    worst = 0.0
    for t in (55.0, 115.0, 175.0, 235.0, 315.0):
        est = run.scene(t, "sensors")
        true = run.scene(t, "world")
        assert est.poses_from == "sensors" and true.poses_from == "world" and est.ids == true.ids
        assert all(m.pose == MEASURED for m in est.modules)
        err = np.linalg.norm(est.tips() - true.tips(), axis=2)
        for i, m in enumerate(est.ids):
            ratio = err[i].max() / path_length(m, parents, levels)
            worst = max(worst, ratio)
            assert ratio <= TOLERANCE_PER_METRE, (t, m, err[i])
    # the bent branch is bent in the estimate too: RPN4's tips hang below its base after 120°
    est = run.scene(315.0, "sensors")
    i = est.ids.index("RPN4")
    assert est.tips()[i, :, 2].max() < est.origin[i, 2]
    assert worst > 0.0  # noise is there


def test_a_failed_accelerometer_in_a_twin_run_gives_the_design_pose_flagged():
    _twin, run = _run(4, fail={"RPN4": (True, True), "RPN5": (True, False)}, fail_at=150.0)
    scene = run.scene(170.0, "sensors")
    mods = {m.id: m for m in scene.modules}
    assert mods["RPN4"].pose == DESIGN and mods["RPN4"].flagged
    assert mods["RPN5"].pose == ONE_LEAF and not mods["RPN5"].flagged
    assert scene.flagged == ["RPN4"]
    # before the failure RPN4 was measured (bent over by 120°), after it stands as designed
    before = run.scene(140.0, "sensors")
    i = before.ids.index("RPN4")
    assert before.modules[i].pose == MEASURED and before.tips()[i, :, 2].max() < before.origin[i, 2]
    j = scene.ids.index("RPN4")
    truth = run.scene(170.0, "world")
    design = scene.R[scene.ids.index("RPN2")] @ np.array(
        [
            [math.cos(math.radians(30)), 0, math.sin(math.radians(30))],
            [0, 1, 0],
            [-math.sin(math.radians(30)), 0, math.cos(math.radians(30))],
        ]
    )
    np.testing.assert_allclose(scene.R[j], design, atol=1e-9)  # continues RPN2's leaf-2 arm
    assert np.linalg.norm(scene.tips()[j] - truth.tips()[j], axis=1).max() > 0.2  # which is not where it is
