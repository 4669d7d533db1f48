"""Triangle meshes of the plant in space (pure numpy): tubes, node spheres, lamp cones, shades.

Shared by the 3D view (the figure's ``Mesh3d`` traces, drawn by three.js in the dashboard)
and ``vmcbraid export`` (trimesh), so both draw the same geometry: metres, world frame (``z``
up). Every builder takes many pieces at once and returns one vertex array and one face array
(indices into it).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

from ..model.geometry import shade_axes


def _frames(axis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors across each unit ``axis`` (n, 3), forming a right-handed frame."""
    helper = np.where(np.abs(axis[:, 2:3]) < 0.9, np.array([[0.0, 0.0, 1.0]]), np.array([[1.0, 0.0, 0.0]]))
    u = np.cross(axis, helper)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    v = np.cross(axis, u)
    return u, v


def tubes(
    a: np.ndarray, b: np.ndarray, radius: np.ndarray, sides: int = 10, caps: bool = True
) -> tuple[np.ndarray, np.ndarray]:
    """Cylinders from ``a[i]`` to ``b[i]`` (n, 3) of ``radius[i]`` (n,).

    Returns:
        ``(vertices (n·(2·sides + 2·caps), 3), faces (n·(2·sides + 2·sides·caps), 3))``,
        tube ``i`` owning a contiguous block of each (:func:`tube_counts`).
    """
    a = np.asarray(a, dtype=float).reshape(-1, 3)
    b = np.asarray(b, dtype=float).reshape(-1, 3)
    r = np.broadcast_to(np.asarray(radius, dtype=float), (len(a),))
    n = len(a)
    if n == 0:
        return np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64)
    d = b - a
    length = np.linalg.norm(d, axis=1)
    axis = d / np.where(length > 1e-12, length, 1.0)[:, None]
    axis[length <= 1e-12] = (0.0, 0.0, 1.0)
    u, v = _frames(axis)
    ang = np.linspace(0.0, 2.0 * math.pi, sides, endpoint=False)
    ring = np.cos(ang)[None, :, None] * u[:, None, :] + np.sin(ang)[None, :, None] * v[:, None, :]  # (n, s, 3)
    ring = ring * r[:, None, None]
    bottom = a[:, None, :] + ring
    top = b[:, None, :] + ring
    parts = [bottom, top]
    if caps:
        parts += [a[:, None, :], b[:, None, :]]
    verts = np.concatenate(parts, axis=1)  # (n, 2s + 2c, 3)
    per = verts.shape[1]
    k = np.arange(sides)
    k1 = (k + 1) % sides
    side = np.concatenate([np.stack([k, k1, sides + k1], 1), np.stack([k, sides + k1, sides + k], 1)])
    faces = [side]
    if caps:
        cb, ct = 2 * sides, 2 * sides + 1
        faces += [np.stack([np.full(sides, cb), k1, k], 1), np.stack([np.full(sides, ct), sides + k, sides + k1], 1)]
    f = np.concatenate(faces)  # (F, 3) for one tube
    offsets = (np.arange(n) * per)[:, None, None]
    return verts.reshape(-1, 3), (f[None, :, :] + offsets).reshape(-1, 3)


def discs(center: np.ndarray, normal: np.ndarray, radius: np.ndarray, sides: int = 10) -> tuple[np.ndarray, np.ndarray]:
    """Flat discs (triangle fans) at ``center`` (n, 3) facing ``normal`` (n, 3), of ``radius``
    (n,), their rims where :func:`tubes` with the same ``sides`` puts a tube's ring.

    Returns:
        ``(vertices (n·(sides + 1), 3), faces (n·sides, 3))``: disc ``i`` owns a block of
        each, its centre first.
    """
    c = np.asarray(center, dtype=float).reshape(-1, 3)
    d = np.asarray(normal, dtype=float).reshape(-1, 3)
    r = np.broadcast_to(np.asarray(radius, dtype=float), (len(c),))
    n = len(c)
    if n == 0:
        return np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64)
    length = np.linalg.norm(d, axis=1)
    axis = d / np.where(length > 1e-12, length, 1.0)[:, None]
    axis[length <= 1e-12] = (0.0, 0.0, 1.0)
    u, v = _frames(axis)
    ang = np.linspace(0.0, 2.0 * math.pi, sides, endpoint=False)
    ring = c[:, None, :] + r[:, None, None] * (
        np.cos(ang)[None, :, None] * u[:, None, :] + np.sin(ang)[None, :, None] * v[:, None, :]
    )
    verts = np.concatenate([c[:, None, :], ring], axis=1)  # (n, 1 + s, 3)
    k = np.arange(sides)
    f = np.stack([np.zeros(sides, dtype=np.int64), 1 + k, 1 + (k + 1) % sides], 1)
    offsets = (np.arange(n) * (sides + 1))[:, None, None]
    return verts.reshape(-1, 3), (f[None, :, :] + offsets).reshape(-1, 3)


def tube_counts(sides: int = 10, caps: bool = True) -> tuple[int, int]:
    """Vertices and faces of one tube made by :func:`tubes`."""
    return 2 * sides + (2 if caps else 0), 2 * sides + (2 * sides if caps else 0)


def _unit_sphere(rings: int, sides: int) -> tuple[np.ndarray, np.ndarray]:
    lat = np.linspace(0.0, math.pi, rings + 1)[1:-1]
    lon = np.linspace(0.0, 2.0 * math.pi, sides, endpoint=False)
    body = np.stack(
        [
            np.sin(lat)[:, None] * np.cos(lon)[None, :],
            np.sin(lat)[:, None] * np.sin(lon)[None, :],
            np.repeat(np.cos(lat)[:, None], sides, axis=1),
        ],
        axis=2,
    ).reshape(-1, 3)
    verts = np.concatenate([[[0.0, 0.0, 1.0]], body, [[0.0, 0.0, -1.0]]])
    faces = []
    k = np.arange(sides)
    k1 = (k + 1) % sides
    faces.append(np.stack([np.zeros(sides, dtype=int), 1 + k, 1 + k1], 1))
    for i in range(rings - 2):
        a0, b0 = 1 + i * sides, 1 + (i + 1) * sides
        faces.append(np.stack([a0 + k, b0 + k, b0 + k1], 1))
        faces.append(np.stack([a0 + k, b0 + k1, a0 + k1], 1))
    last = len(verts) - 1
    base = 1 + (rings - 2) * sides
    faces.append(np.stack([np.full(sides, last), base + k1, base + k], 1))
    return verts, np.concatenate(faces)


_SPHERE = _unit_sphere(6, 10)


def spheres(center: np.ndarray, radius: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Low-polygon spheres (52 vertices each) at ``center`` (n, 3) of ``radius`` (n,)."""
    c = np.asarray(center, dtype=float).reshape(-1, 3)
    r = np.broadcast_to(np.asarray(radius, dtype=float), (len(c),))
    sv, sf = _SPHERE
    verts = c[:, None, :] + sv[None, :, :] * r[:, None, None]
    faces = sf[None, :, :] + (np.arange(len(c)) * len(sv))[:, None, None]
    return verts.reshape(-1, 3), faces.reshape(-1, 3)


def sphere_counts() -> tuple[int, int]:
    """Vertices and faces of one sphere made by :func:`spheres`."""
    return len(_SPHERE[0]), len(_SPHERE[1])


def cone(
    apex: ArrayLike, direction: ArrayLike, half_angle_deg: float, length: float, sides: int = 24
) -> tuple[np.ndarray, np.ndarray]:
    """An open cone (a lamp's beam): apex, axis ``direction``, half opening angle, slant length."""
    d = np.asarray(direction, dtype=float)
    d = d / (np.linalg.norm(d) or 1.0)
    half = math.radians(min(max(half_angle_deg, 1.0), 89.0))
    u, v = _frames(d[None, :])
    ang = np.linspace(0.0, 2.0 * math.pi, sides, endpoint=False)
    rim = (
        np.asarray(apex, dtype=float)
        + d * length * math.cos(half)
        + length * math.sin(half) * (np.cos(ang)[:, None] * u[0] + np.sin(ang)[:, None] * v[0])
    )
    verts = np.concatenate([np.asarray(apex, dtype=float)[None, :], rim])
    k = np.arange(sides)
    faces = np.stack([np.zeros(sides, dtype=int), 1 + k, 1 + (k + 1) % sides], 1)
    return verts, faces


def rectangle(
    center: ArrayLike, normal: ArrayLike, size: tuple[float, float], thickness: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """A shade: a rectangle (or a thin box when ``thickness`` > 0) as the twin's world
    places it (height along the world's up projected onto it, along +y when it lies flat)."""
    n, uax, vax = shade_axes(normal)
    c = np.asarray(center, dtype=float)
    w, h = size[0] / 2.0, size[1] / 2.0
    quad = np.array([c - w * uax - h * vax, c + w * uax - h * vax, c + w * uax + h * vax, c - w * uax + h * vax])
    if thickness <= 0.0:
        return quad, np.array([[0, 1, 2], [0, 2, 3]])
    t = n * thickness / 2.0
    verts = np.concatenate([quad - t, quad + t])
    faces = np.array(
        [
            [0, 2, 1],
            [0, 3, 2],
            [4, 5, 6],
            [4, 6, 7],
            [0, 1, 5],
            [0, 5, 4],
            [1, 2, 6],
            [1, 6, 5],
            [2, 3, 7],
            [2, 7, 6],
            [3, 0, 4],
            [3, 4, 7],
        ]
    )
    return verts, faces
