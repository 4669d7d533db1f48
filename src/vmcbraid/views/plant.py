"""The structure as a plant: positions, colours and widths shared by the dashboard and figures.

Pure computation over a :class:`~vmcbraid.views.view.StationSnapshot` (no Dash, no
matplotlib). Every module is drawn as a Y: its root node below the fork and its two leaf
nodes ``RPN1-1`` (left) and ``RPN1-2`` (right) above it. A child module's root stands above
the leaf port it is plugged into, so the plant grows upward from the root module at the
bottom. Coordinates are in layout units with ``z`` growing upward.

Colour follows R on the paper's scale (dark red for the least resource, through red,
orange, yellow, green and blue, to purple for the most), on the fixed range 0..1 so colours
mean the same in every snapshot. A vessel's width follows V relative to the widest vessel of
the snapshot (V itself spans orders of magnitude: ``V = S^β`` with ``S ≤ σ`` at a tip).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from typing import Any

from ..model import ConfigError, Genome, Structure
from ..model.advisor import LeafRank, natural_key, rank_free_leaves
from ..model.multistart import history_words, plant_history
from ..model.structure import LEAVES_PER_MODULE, LeafPort
from ..telemetry.health import ModuleStatus
from ..telemetry.schema import IterationRecord
from .view import StationSnapshot

#: The paper's resource scale: (position 0..1, colour), least resource first.
RESOURCE_SCALE: tuple[tuple[float, str], ...] = (
    (0.00, "#4a0000"),  # dark red: least resource
    (0.15, "#b00000"),
    (0.30, "#ff3c00"),
    (0.45, "#ff9900"),
    (0.60, "#e8d800"),
    (0.72, "#2ca02c"),
    (0.86, "#1f5fd0"),
    (1.00, "#7a1fa2"),  # purple: most resource
)

#: Vessel widths (px in the dashboard, scaled to points in figures).
MIN_WIDTH = 2.0
MAX_WIDTH = 16.0

#: Layout units: horizontal slot per leaf, height of a module's arm, gap to a child root.
SLOT = 1.0
ARM = 1.0
PLUG = 0.8


def _hex(c: str) -> tuple[int, int, int]:
    return int(c[1:3], 16), int(c[3:5], 16), int(c[5:7], 16)


def resource_colour(R: float) -> str:
    """The colour of resource ``R`` (0..1, clamped) on the paper's scale, as ``#rrggbb``."""
    x = min(max(float(R), 0.0), 1.0)
    for (x0, c0), (x1, c1) in itertools.pairwise(RESOURCE_SCALE):
        if x <= x1:
            f = 0.0 if x1 == x0 else (x - x0) / (x1 - x0)
            a, b = _hex(c0), _hex(c1)
            rgb = [round(a[k] + f * (b[k] - a[k])) for k in range(3)]
            return "#{:02x}{:02x}{:02x}".format(*rgb)
    return RESOURCE_SCALE[-1][1]


def vessel_width(V: float, V_max: float) -> float:
    """Width of a vessel with value ``V`` when the widest vessel of the snapshot has ``V_max``."""
    if V_max <= 0.0:
        return MIN_WIDTH
    return MIN_WIDTH + (MAX_WIDTH - MIN_WIDTH) * min(max(V / V_max, 0.0), 1.0)


@dataclass(slots=True)
class PlantNode:
    """A node of the drawing: a module's root or one of its leaves.

    Attributes:
        id: ``RPN2`` for a root, ``RPN2-1`` for a leaf.
        module: the module id.
        kind: ``"root"`` or ``"leaf"``.
        leaf: 1 or 2 for a leaf, 0 for a root.
        x, z: position in layout units (z grows upward).
        R: resource at the node (the module's R at its root, R_out at a leaf); None without data.
        colour: ``#rrggbb`` from :func:`resource_colour` (grey without data).
        label: text shown next to the node.
        free: True for a leaf with no child plugged in (a growing tip).
        share: for a free leaf, its share of the free-leaf resource (0..1).
        suggested: True for the free leaf with the highest R.
        stale: the module's telemetry is stale.
        missing: no record of the module has arrived yet.
    """

    id: str
    module: str
    kind: str
    leaf: int
    x: float
    z: float
    R: float | None
    colour: str
    label: str
    free: bool = False
    share: float | None = None
    suggested: bool = False
    stale: bool = False
    missing: bool = False


@dataclass(slots=True)
class PlantEdge:
    """An arrow of the drawing.

    Attributes:
        id: unique id, e.g. ``RPN2>RPN2-1`` or ``RPN2-1>RPN3``.
        source, target: node ids (resource flows from source to target).
        kind: ``"vessel"`` (root to leaf inside a module) or ``"plug"`` (leaf to child root).
        V: the vessel value for a vessel edge (None for plugs or without data).
        width: drawing width (see :func:`vessel_width`; plugs are :data:`MIN_WIDTH`).
        connected: False when the connectivity file says plugged but the modules report
            the link as not connected (or one side sent nothing yet).
        stale: either end belongs to a stale module.
    """

    id: str
    source: str
    target: str
    kind: str
    V: float | None
    width: float
    connected: bool = True
    stale: bool = False


@dataclass(slots=True)
class Plant:
    """The drawing of one snapshot.

    Attributes:
        time: the snapshot's station time (seconds).
        nodes, edges: the drawing.
        ranking: free leaves by resource, most first (``ranking[0]`` is the suggestion).
        modules: module ids in drawing order.
    """

    time: float
    nodes: list[PlantNode] = field(default_factory=list)
    edges: list[PlantEdge] = field(default_factory=list)
    ranking: list[LeafRank] = field(default_factory=list)
    modules: list[str] = field(default_factory=list)

    @property
    def suggestion(self) -> LeafRank | None:
        return self.ranking[0] if self.ranking else None

    def node(self, node_id: str) -> PlantNode:
        for n in self.nodes:
            if n.id == node_id:
                return n
        raise KeyError(node_id)


def _module_ids(snapshot: StationSnapshot) -> list[str]:
    ids = set(snapshot.records) | set(snapshot.status) | set(snapshot.parents)
    for ports in snapshot.parents.values():
        for p in ports:
            try:
                ids.add(LeafPort.parse(p).module)
            except ValueError:
                continue
    return sorted(ids, key=natural_key)


def _parent_ports(snapshot: StationSnapshot, modules: set[str]) -> dict[str, list[LeafPort]]:
    out: dict[str, list[LeafPort]] = {}
    for child, ports in snapshot.parents.items():
        parsed = []
        for p in ports:
            try:
                lp = LeafPort.parse(p)
            except ValueError:
                continue
            if lp.module in modules and lp.module != child:
                parsed.append(lp)
        out[child] = parsed
    return out


def layout(modules: list[str], parents: dict[str, list[LeafPort]]) -> dict[str, tuple[float, float]]:
    """Positions ``(x, z)`` of every root and leaf node, root module at the bottom.

    A layered layout: each module stands on the first of its parent ports; a module's
    two leaves share the width of what grows on them (one slot for a free leaf), so
    branches never overlap. Modules with no parent (several roots, or a module whose
    parent is unknown) stand side by side on the ground.

    Args:
        modules: module ids in the order to place roots.
        parents: per module, the leaf ports its root is plugged into (first = carrier).

    Returns:
        Node id (``RPN1``, ``RPN1-1``, ...) to ``(x, z)``.
    """
    kids: dict[tuple[str, int], list[str]] = {}
    carrier: dict[str, LeafPort] = {}
    for m in modules:
        ports = parents.get(m, [])
        if ports:
            carrier[m] = ports[0]
    # drop carriers that would make a cycle (a malformed connectivity file)
    for m in list(carrier):
        seen = {m}
        cur = carrier.get(m)
        while cur is not None:
            if cur.module in seen:
                del carrier[m]
                break
            seen.add(cur.module)
            cur = carrier.get(cur.module)
    for m in modules:
        if m in carrier:
            kids.setdefault((carrier[m].module, carrier[m].leaf), []).append(m)

    width_memo: dict[str, float] = {}

    def width(m: str) -> float:
        if m not in width_memo:
            width_memo[m] = sum(leaf_width(m, leaf) for leaf in range(1, LEAVES_PER_MODULE + 1))
        return width_memo[m]

    def leaf_width(m: str, leaf: int) -> float:
        return max(SLOT, sum(width(c) for c in kids.get((m, leaf), [])))

    pos: dict[str, tuple[float, float]] = {}

    def place(m: str, left: float, z_root: float) -> None:
        z_leaf = z_root + ARM
        leaf_x = []
        for leaf in range(1, LEAVES_PER_MODULE + 1):
            span = leaf_width(m, leaf)
            children = kids.get((m, leaf), [])
            if children:
                x0 = left + (span - sum(width(c) for c in children)) / 2
                for c in children:
                    place(c, x0, z_leaf + PLUG)
                    x0 += width(c)
                x = sum(pos[c][0] for c in children) / len(children)
            else:
                x = left + span / 2
            pos[f"{m}-{leaf}"] = (x, z_leaf)
            leaf_x.append(x)
            left += span
        pos[m] = (sum(leaf_x) / len(leaf_x), z_root)

    left = 0.0
    for m in modules:
        if m not in carrier:
            place(m, left, 0.0)
            left += width(m) + SLOT / 2
    return pos


ARM_SPLAY = 30.0
"""Degrees between a module's stem and each arm (every level, docs/twin.md)."""


def _arm(leaf: int) -> tuple[tuple[float, float, float], ...]:
    """Rotation from a module's frame to its arm ``leaf``'s (about y by ∓30°), as rows."""
    t = math.radians(-ARM_SPLAY if leaf == 1 else ARM_SPLAY)
    c, s = math.cos(t), math.sin(t)
    return ((c, 0.0, s), (0.0, 1.0, 0.0), (-s, 0.0, c))


def _up_in_module(rec: IterationRecord) -> tuple[float, float, float] | None:
    """World "up" in the module's own frame (x towards leaf 2, z along its stem), from its
    two leaves' accelerometers (each reads up in its board's axes; the boards sit on arms
    splayed ±30° about the module's y axis). None without a usable reading."""
    acc = [0.0, 0.0, 0.0]
    n = 0
    for leaf, a in enumerate(rec.accel, start=1):
        v = [float(x) for x in a]
        g = math.sqrt(sum(x * x for x in v))
        if not 0.5 <= g <= 2.0:  # no reading, or not at rest
            continue
        R = _arm(leaf)
        for i in range(3):
            acc[i] += sum(R[i][k] * v[k] for k in range(3)) / g
        n += 1
    if not n:
        return None
    norm = math.sqrt(sum(x * x for x in acc)) or 1.0
    return (acc[0] / norm, acc[1] / norm, acc[2] / norm)


def module_leans(records: dict[str, IterationRecord], carrier: dict[str, str]) -> dict[str, float]:
    """Per module, how far it leans from where it stands (degrees; positive: towards its
    leaf 1, the left in the drawing), from its accelerometers.

    The lean is the angle between the "up" the module's accelerometers read and the "up" of
    its design pose: a root stands upright; a child module continues its parent's arm (drawn
    upright on the leaf in the schematic). Its side is that of the lean's component across
    the drawing (a lean straight towards or away from the viewer is drawn to the left).

    Args:
        records: latest record per module.
        carrier: per child module, the leaf port (``RPN2-1``) it stands on.
    """
    ups = {m: u for m, r in records.items() if (u := _up_in_module(r)) is not None}
    out: dict[str, float] = {}
    for m, up in ups.items():
        port = carrier.get(m)
        if port is None:
            design = (0.0, 0.0, 1.0)
        else:
            parent, _, leaf = port.rpartition("-")
            if parent not in ups or leaf not in ("1", "2"):
                continue
            R = _arm(int(leaf))  # the child's frame is its parent's turned onto that arm
            pu = ups[parent]
            dx, dy, dz = (sum(R[k][i] * pu[k] for k in range(3)) for i in range(3))  # R^T · up
            design = (float(dx), float(dy), float(dz))
        cos = max(-1.0, min(1.0, sum(a * b for a, b in zip(up, design))))
        angle = math.degrees(math.acos(cos))
        out[m] = angle if up[0] - design[0] >= -1e-3 else -angle
    return {m: a for m, a in out.items() if abs(a) >= LEAN_SHOWN}


LEAN_SHOWN = 5.0
"""Leans smaller than this (degrees) are drawn upright (sensor noise, small bends)."""


def _rotate_branches(
    pos: dict[str, tuple[float, float]], modules: list[str], carrier: dict[str, str], leans: dict[str, float]
) -> dict[str, tuple[float, float]]:
    """Turn each leaning module, with everything that grows on it, about its root node."""
    kids: dict[str, list[str]] = {}
    for m, port in carrier.items():
        kids.setdefault(port.rpartition("-")[0], []).append(m)

    def subtree(m: str) -> list[str]:
        out, todo = [], [m]
        while todo:
            cur = todo.pop()
            if cur in out:
                continue
            out.append(cur)
            todo.extend(kids.get(cur, []))
        return out

    order = [m for m in modules if m not in carrier]
    i = 0
    while i < len(order):  # roots first, then down the tree
        order.extend(k for k in kids.get(order[i], []) if k not in order)
        i += 1
    for m in order:
        a = leans.get(m)
        if not a or m not in pos:
            continue
        cx, cz = pos[m]
        c, s = math.cos(math.radians(a)), math.sin(math.radians(a))
        for sub in subtree(m):
            for nid in (sub, f"{sub}-1", f"{sub}-2"):
                if nid in pos and nid != m:
                    x, z = pos[nid][0] - cx, pos[nid][1] - cz
                    pos[nid] = (cx + c * x - s * z, cz + s * x + c * z)
    return pos


def build_plant(snapshot: StationSnapshot, tilt: bool = True) -> Plant:
    """The drawing of a snapshot: nodes, arrows, colours, widths and the suggestion.

    With ``tilt``, a module that leans (measured by its accelerometers, :func:`module_leans`)
    is drawn turned by its lean about its root, with everything that grows on it."""
    modules = _module_ids(snapshot)
    mset = set(modules)
    parents = _parent_ports(snapshot, mset)
    pos = layout(modules, parents)
    records = snapshot.records
    if tilt:
        carrier = {m: str(ports[0]) for m, ports in parents.items() if ports}
        leans = module_leans({m: r for m, r in records.items() if m in mset}, carrier)
        if leans:
            pos = _rotate_branches(pos, modules, carrier, leans)

    free_R: dict[str, float] = {}
    for m in modules:
        latest = records.get(m)
        if latest is not None:
            free_R.update(latest.free_leaf_R())
    ranking = rank_free_leaves(free_R) if free_R else []
    shares = {r.port: r.share for r in ranking}
    best = ranking[0].port if ranking else None

    V_max = max((v for r in records.values() for v in r.V), default=0.0)

    def is_stale(m: str) -> bool:
        st: ModuleStatus | None = snapshot.status.get(m)
        return bool(st and st.stale)

    plant = Plant(time=snapshot.time, ranking=ranking, modules=modules)
    for m in modules:
        rec: IterationRecord | None = records.get(m)
        stale, missing = is_stale(m), rec is None
        x, z = pos[m]
        plant.nodes.append(
            PlantNode(
                id=m,
                module=m,
                kind="root",
                leaf=0,
                x=x,
                z=z,
                R=None if rec is None else rec.R,
                colour="#b8b8b8" if rec is None else resource_colour(rec.R),
                label=m,
                stale=stale,
                missing=missing,
            )
        )
        for leaf in range(1, LEAVES_PER_MODULE + 1):
            nid = f"{m}-{leaf}"
            R = None if rec is None else rec.R_out[leaf - 1]
            free = nid in shares
            label = nid
            if nid == best:
                label = f"★ {nid} {100 * shares[nid]:.0f}%"
            x, z = pos[nid]
            plant.nodes.append(
                PlantNode(
                    id=nid,
                    module=m,
                    kind="leaf",
                    leaf=leaf,
                    x=x,
                    z=z,
                    R=R,
                    colour="#b8b8b8" if R is None else resource_colour(R),
                    label=label,
                    free=free,
                    share=shares.get(nid),
                    suggested=nid == best,
                    stale=stale,
                    missing=missing,
                )
            )
            V = None if rec is None else rec.V[leaf - 1]
            plant.edges.append(
                PlantEdge(
                    id=f"{m}>{nid}",
                    source=m,
                    target=nid,
                    kind="vessel",
                    V=V,
                    width=MIN_WIDTH if V is None else vessel_width(V, V_max),
                    stale=stale,
                )
            )
    for child in modules:
        crec = records.get(child)
        for p in parents.get(child, []):
            prec = records.get(p.module)
            connected = (
                crec is not None
                and prec is not None
                and prec.child_connected[p.leaf - 1]
                and any(crec.parent_connected)
            )
            plant.edges.append(
                PlantEdge(
                    id=f"{p}>{child}",
                    source=str(p),
                    target=child,
                    kind="plug",
                    V=None,
                    width=MIN_WIDTH,
                    connected=connected,
                    stale=is_stale(child) or is_stale(p.module),
                )
            )
    return plant


# --- does the suggestion depend on the plant's history? -------------------------------------
#: seconds of station time between two analyses of the same structure
HISTORY_EVERY = 5.0


def snapshot_structure(snapshot: StationSnapshot) -> Structure | None:
    """The structure the connectivity (``snapshot.parents``) and the records describe, or
    None when they do not make one (a port used twice, a cycle: a bad connectivity file)."""
    modules = _module_ids(snapshot)
    st = Structure()
    try:
        for m in modules:
            st.add_module(m)
        for m, ports in _parent_ports(snapshot, set(modules)).items():
            for p in ports:
                st.attach(m, p)
    except ConfigError:
        return None
    return st


class HistoryAdvisor:
    """Whether the live suggestion depends on the plant's history, from snapshots.

    :func:`vmcbraid.model.multistart.plant_history` (the answer the twin's summary gives too)
    from the modules' latest vessels and sensors, at most every ``every`` seconds of station
    time for the same structure (and at once when the structure changes), plus
    ``genome_checksum`` (of the genome assumed); None when the structure is unknown or no
    module of it has reported yet.

    Args:
        genome: the genome the modules run (default: the paper's); the analysis needs it,
            the telemetry carries only its checksum.
        every: seconds between analyses.
    """

    def __init__(self, genome: Genome | None = None, every: float = HISTORY_EVERY) -> None:
        self.genome = genome or Genome.PAPER
        self.every = every
        self._key: object = None
        self._time = float("-inf")
        self._last: dict[str, Any] | None = None

    def __call__(self, snapshot: StationSnapshot) -> dict[str, Any] | None:
        st = snapshot_structure(snapshot)
        if st is None or not snapshot.records:
            return None
        key = tuple((m.id, tuple(str(p) for p in m.parents)) for m in st)
        if key == self._key and snapshot.time - self._time < self.every:
            return self._last
        records = {m: r for m, r in snapshot.records.items() if m in st}
        out = plant_history(st, records, self.genome)
        if out is not None:
            out["genome_checksum"] = self.genome.checksum()
        self._key, self._time, self._last = key, snapshot.time, out
        return out


def history_text(h: dict[str, Any] | None) -> str:
    """One line for a person deciding where to braid (empty when history does not matter)."""
    if not h or h.get("history_dependent") is False or "states" not in h:
        return ""
    count, leaf = history_words(h)
    if not h.get("history_dependent"):  # one found, not proved unique
        return f"⚠ {count} (modules on several parents)"
    if h.get("settled"):
        where = "the plant settles in state " + h["reached"]
        if h.get("starved_links"):
            where += f" (no flow from {', '.join(h['starved_links'])})"
    else:
        where = f"the plant is in {h['reached']}, not settled"
    return f"⚠ {count} (modules on several parents): {where}; {leaf}"


def history_lines(h: dict[str, Any] | None) -> list[str]:
    """What ``station next`` and the table of ``twin run`` add when modules hang from several
    parents (:func:`history_text` is the dashboard's one line of it)."""
    if not h or not h.get("several_parents"):
        return []
    who = ", ".join(h["several_parents"])
    count, leaf = history_words(h)
    if not h["history_dependent"]:
        return [
            f"{who} on several parents: {count}"
            + (": the suggestion does not depend on history" if h["history_dependent"] is False else "")
        ]
    out = [f"WARNING: {who} on several parents: {count}; the next growth depends on which one the plant is in."]
    if h["settled"]:
        share = f" ({100 * h['settled_share']:.1f}%)" if h.get("settled_share") is not None else ""
        out.append(
            f"From the modules' current vessels the plant settles in state {h['reached']}"
            + (f" (no flow from {', '.join(h['starved_links'])})" if h["starved_links"] else "")
            + f", where the suggestion is {h['settled_suggestion']}{share}."
        )
    else:
        out.append(
            f"From the modules' current vessels the plant does not settle ({h['reached']}): no settled suggestion."
        )
    text = leaf[0].upper() + leaf[1:]
    if h["suggestion_same_in_all"] is False:
        text += ": " + ", ".join(str(x) for x in h["suggestions"])
    out.append(text + ".")
    return out
