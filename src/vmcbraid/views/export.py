"""The plant at one moment for design tools: a mesh (GLB, OBJ, PLY) and a structure graph.

**Mesh** (trimesh): one object per module, named by its id (``RPN3``): its stem and two
arms as tubes and a sphere at its fork and at each leaf tip, in metres, the world frame
(``z`` up, ``x`` to the right of the experimenter, ``y`` away from them). A tube's radius
is V on the 3D view's fixed scale (:func:`vmcbraid.views.scene.tube_radius`), its vertex
colour R on the paper's scale (grey without data); a node sphere has the colour of the tube
that ends there. With ``environment=True`` each lamp (``lamp <id>``: a sphere and its beam
cone) and shade (``shade <id>``: a 1 cm thick panel) is an object too.

* ``.glb`` (glTF 2.0 binary): one node per object. glTF's own convention is +Y up, so the
  file's root node ``plant`` turns the Z-up data into it; Blender, Rhino and other glTF
  importers turn it back: the plant stands upright.
* ``.obj``: one ``o <id>`` object per module, vertex colours after the coordinates
  (``v x y z r g b``), Z up (in Blender's OBJ import choose "Up: Z").
* ``.ply``: one mesh (all objects), per-vertex RGBA colours, Z up.

**Structure graph** (``.graphml`` or ``.json``): the nodes and arrows of the dashboard's
plant graph — a node per module root (``RPN2``) and per leaf (``RPN2-1``), with level, R,
position (metres) and, for free leaves, the share of the resource; a ``vessel`` edge from
each root to its leaves (V, R_out) and a ``plug`` edge from a leaf to the module plugged
into it. GraphML opens in networkx (``nx.read_graphml``), Gephi, yEd and Cytoscape; the JSON
is networkx's node-link format (``nx.node_link_graph(json.load(f))``, networkx ≥ 3.4).
"""

from __future__ import annotations

import json
import math
import os
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..model.errors import ConfigError
from .mesh import cone, rectangle, spheres, tubes
from .plant import resource_colour
from .scene import Scene

MESH_FORMATS = (".glb", ".obj", ".ply")
GRAPH_FORMATS = (".graphml", ".json")
EXPORT_FORMATS = MESH_FORMATS + GRAPH_FORMATS
SIDES = 16
NODE_SCALE = 1.25
"""A node sphere's radius relative to the thickest tube meeting there."""
NO_DATA = (184, 184, 184, 255)
Z_UP_TO_Y_UP = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, -1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]])
"""The glTF root node's transform: world ``(x, y, z)`` (z up) to glTF ``(x, z, −y)`` (y up)."""


@dataclass(slots=True)
class MeshPart:
    """One object of the export: a name, vertices ``(v, 3)``, faces ``(f, 3)``, RGBA ``(v, 4)``."""

    name: str
    vertices: np.ndarray
    faces: np.ndarray
    colours: np.ndarray


def _rgba(R: float) -> tuple[int, int, int, int]:
    if not math.isfinite(R):
        return NO_DATA
    c = resource_colour(R)
    return int(c[1:3], 16), int(c[3:5], 16), int(c[5:7], 16), 255


def plant_parts(scene: Scene, environment: bool = False) -> list[MeshPart]:
    """The objects of the export (one per module; lamps and shades with ``environment``)."""
    seg = scene.segments()
    n = len(scene.modules)
    parts: list[MeshPart] = []
    if n:
        tv, tf = tubes(seg["a"], seg["b"], seg["radius"], sides=SIDES)
        per_v, per_f = len(tv) // (3 * n), len(tf) // (3 * n)
        forks, tips = scene.forks(), scene.tips()
        rad = seg["radius"].reshape(3, n)  # stem, arm 1, arm 2
        centres = np.concatenate([forks, tips[:, 0], tips[:, 1]])
        radii = np.concatenate([rad.max(axis=0), rad[1], rad[2]]) * NODE_SCALE
        sv, sf = spheres(centres, radii)
        ps_v, ps_f = len(sv) // (3 * n), len(sf) // (3 * n)
        Rv = seg["R"].reshape(3, n)
        for i, m in enumerate(scene.modules):
            vs, fs, cs = [], [], []
            count = 0
            for part in range(3):  # tubes: stem, arm 1, arm 2
                k = part * n + i
                vs.append(tv[k * per_v : (k + 1) * per_v])
                fs.append(tf[k * per_f : (k + 1) * per_f] - k * per_v + count)
                cs.append(np.tile(_rgba(Rv[part, i]), (per_v, 1)))
                count += per_v
            for part, R in ((0, Rv[0, i]), (1, Rv[1, i]), (2, Rv[2, i])):  # nodes: fork, tip 1, tip 2
                k = part * n + i
                vs.append(sv[k * ps_v : (k + 1) * ps_v])
                fs.append(sf[k * ps_f : (k + 1) * ps_f] - k * ps_v + count)
                cs.append(np.tile(_rgba(R), (ps_v, 1)))
                count += ps_v
            parts.append(MeshPart(m.id, np.concatenate(vs), np.concatenate(fs), np.concatenate(cs).astype(np.uint8)))
    if environment:
        for lp in scene.lamps:
            v1, f1 = spheres(np.asarray(lp.position, dtype=float)[None, :], np.array([0.05]))
            pieces = [(v1, f1)]
            if lp.beam_width < 360.0:
                pieces.append(cone(lp.position, lp.direction, lp.beam_width / 2.0, 0.4))
            parts.append(_joined(f"lamp {lp.id}", pieces, (242, 180, 0, 255) if lp.on else (136, 136, 136, 255)))
        for sh in scene.shades:
            v, f = rectangle(sh.center, sh.normal, sh.size, thickness=0.01)
            parts.append(_joined(f"shade {sh.id}", [(v, f)], (90, 90, 90, round(255 * max(0.15, sh.opacity)))))
    return parts


def _joined(name: str, pieces: list[tuple[np.ndarray, np.ndarray]], rgba: tuple[int, int, int, int]) -> MeshPart:
    vs, fs, off = [], [], 0
    for v, f in pieces:
        vs.append(v)
        fs.append(f + off)
        off += len(v)
    verts = np.concatenate(vs)
    return MeshPart(name, verts, np.concatenate(fs), np.tile(np.array(rgba, dtype=np.uint8), (len(verts), 1)))


def export_scene(scene: Scene, path: str | os.PathLike[str], environment: bool = False) -> dict[str, Any]:
    """Write the scene to ``path``; the format follows its suffix (:data:`EXPORT_FORMATS`).

    Returns:
        What was written: ``path``, ``format``, ``modules``, ``objects``, ``vertices``,
        ``faces`` (meshes) or ``nodes``, ``edges`` (graphs), ``bounds`` (metres, z up).
    """
    from ..files import check_output, write_output

    p = check_output(path, key="-o")
    data, info = export_bytes(scene, p.suffix.lower(), environment)
    write_output(p, data, key="-o")
    return {"path": str(Path(path)), **info}


def export_bytes(scene: Scene, suffix: str, environment: bool = False) -> tuple[bytes, dict[str, Any]]:
    """The file's bytes for a suffix of :data:`EXPORT_FORMATS` (the dashboard's download)."""
    suffix = suffix.lower()
    if suffix not in EXPORT_FORMATS:
        raise ConfigError(
            f"unknown output format {suffix or '(no suffix)'!r}; expected one of {', '.join(EXPORT_FORMATS)}", key="-o"
        )
    lo, hi = scene.bounds()
    base = {"format": suffix[1:], "modules": len(scene.modules), "bounds": [lo.tolist(), hi.tolist()]}
    if suffix in GRAPH_FORMATS:
        graph = structure_graph(scene)
        data = graphml(graph) if suffix == ".graphml" else (json.dumps(graph, indent=1) + "\n").encode("utf-8")
        return data, {**base, "nodes": len(graph["nodes"]), "edges": len(graph["edges"])}
    # trimesh (the station extra) only for a mesh file
    import trimesh

    parts = plant_parts(scene, environment)
    meshes = [
        trimesh.Trimesh(vertices=pt.vertices, faces=pt.faces, vertex_colors=pt.colours, process=False) for pt in parts
    ]
    info = {
        **base,
        "objects": len(parts),
        "vertices": int(sum(len(pt.vertices) for pt in parts)),
        "faces": int(sum(len(pt.faces) for pt in parts)),
    }
    if suffix == ".ply":
        merged = trimesh.util.concatenate(meshes) if meshes else trimesh.Trimesh()
        assert isinstance(merged, trimesh.Trimesh)  # meshes concatenate to a mesh
        return _file_bytes(merged.export(file_type="ply")), info
    ts = trimesh.Scene()
    if suffix == ".glb":
        ts.graph.update(frame_from=ts.graph.base_frame, frame_to="plant", matrix=Z_UP_TO_Y_UP)
        for pt, mesh in zip(parts, meshes):
            ts.add_geometry(mesh, node_name=pt.name, geom_name=pt.name, parent_node_name="plant")
        return _file_bytes(ts.export(file_type="glb")), info
    for pt, mesh in zip(parts, meshes):
        ts.add_geometry(mesh, node_name=pt.name, geom_name=pt.name)
    return _file_bytes(ts.export(file_type="obj", include_color=True, include_normals=False)), info


def _file_bytes(data: bytes | str | dict[Any, Any]) -> bytes:
    """What trimesh exported, as the file's bytes (a text format comes as str)."""
    if isinstance(data, bytes):
        return data
    if isinstance(data, str):
        return data.encode("utf-8")
    raise TypeError(f"trimesh exported {type(data).__name__}, not the bytes of a file")


def structure_graph(scene: Scene) -> dict[str, Any]:
    """The structure as networkx node-link data (directed): roots, leaves, vessels, plugs."""
    tips = scene.tips() if scene.modules else np.zeros((0, 2, 3))
    shares = {r.port: r.share for r in scene.ranking}
    sug = scene.suggestion.port if scene.suggestion else None
    nodes: list[dict[str, Any]] = []
    edges: list[dict[str, Any]] = []

    def num(v: float | None) -> float:
        return float("nan") if v is None else float(v)

    for i, m in enumerate(scene.modules):
        o = scene.origin[i]
        nodes.append(
            {
                "id": m.id,
                "kind": "root",
                "module": m.id,
                "level": m.level,
                "R": num(m.R),
                "x": float(o[0]),
                "y": float(o[1]),
                "z": float(o[2]),
                "pose": m.pose_text,
                "flagged": m.flagged,
                "uncertainty": None if m.uncertainty is None else float(m.uncertainty),
                "ill_conditioned": m.ill_conditioned,
                "stale": m.stale,
            }
        )
        for leaf in (1, 2):
            port = f"{m.id}-{leaf}"
            t = tips[i, leaf - 1]
            node = {
                "id": port,
                "kind": "leaf",
                "module": m.id,
                "level": m.level,
                "R": num(m.R_out[leaf - 1]),
                "x": float(t[0]),
                "y": float(t[1]),
                "z": float(t[2]),
                "free": port in shares,
                "suggested": port == sug,
            }
            if port in shares:
                node["share"] = float(shares[port])
            nodes.append(node)
            edges.append(
                {
                    "source": m.id,
                    "target": port,
                    "kind": "vessel",
                    "V": num(m.V[leaf - 1]),
                    "R_out": num(m.R_out[leaf - 1]),
                }
            )
    ids = {m.id for m in scene.modules}
    for child, ports in scene.parents.items():
        if child not in ids:
            continue
        for p in ports:
            if p.rpartition("-")[0] in ids:
                edges.append({"source": p, "target": child, "kind": "plug"})
    return {
        "directed": True,
        "multigraph": False,
        "graph": {
            "name": "vmc-braid structure",
            "time": scene.time,
            "since_start": scene.time - scene.start,
            "units": "metres, z up",
            "poses": scene.poses_from,
            "suggestion": sug,
        },
        "nodes": nodes,
        "edges": edges,
    }


def graphml(graph: dict[str, Any]) -> bytes:
    """GraphML text of :func:`structure_graph`'s data (typed keys for every attribute)."""
    ns = "http://graphml.graphdrawing.org/xmlns"
    root = ET.Element("graphml", {"xmlns": ns})
    types: dict[tuple[str, str], str] = {}

    def kind(v: Any) -> str:
        return (
            "boolean"
            if isinstance(v, bool)
            else "double"
            if isinstance(v, float)
            else "int"
            if isinstance(v, int)
            else "string"
        )

    for where, items in (("node", graph["nodes"]), ("edge", graph["edges"])):
        for it in items:
            for k, v in it.items():
                if k in ("id", "source", "target"):
                    continue
                types.setdefault((where, k), kind(v))
    for k, v in graph["graph"].items():
        if v is not None:
            types.setdefault(("graph", k), kind(v))
    key_id = {}
    for n, ((where, k), t) in enumerate(sorted(types.items())):
        key_id[(where, k)] = f"d{n}"
        ET.SubElement(root, "key", {"id": f"d{n}", "for": where, "attr.name": k, "attr.type": t})
    g = ET.SubElement(root, "graph", {"id": "G", "edgedefault": "directed"})

    def text(v: Any) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, float):
            return "NaN" if math.isnan(v) else repr(v)
        return str(v)

    for k, v in graph["graph"].items():
        if v is not None:
            ET.SubElement(g, "data", {"key": key_id[("graph", k)]}).text = text(v)
    for it in graph["nodes"]:
        el = ET.SubElement(g, "node", {"id": it["id"]})
        for k, v in it.items():
            if k != "id":
                ET.SubElement(el, "data", {"key": key_id[("node", k)]}).text = text(v)
    for it in graph["edges"]:
        el = ET.SubElement(g, "edge", {"source": it["source"], "target": it["target"]})
        for k, v in it.items():
            if k not in ("source", "target"):
                ET.SubElement(el, "data", {"key": key_id[("edge", k)]}).text = text(v)
    ET.indent(root)
    return b'<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="utf-8") + b"\n"
