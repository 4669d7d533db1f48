"""Shading: the light at every photoresistor, by tracing rays (pure numpy).

Light at a photoresistor (calibrated units: 1 = the bright calibration level):

* ambient room light: ``ambient`` times a sum over fixed sky directions (more from above
  than from the floor), each direction occluded by shades and by the structure's tubes;
* lamps: point sources with intensity (calibrated units at 1 m, inverse-square), a beam
  direction and a beam width (full width at half maximum, degrees), occluded likewise;
* the sun (optional, :mod:`vmcbraid.twin.sun`): parallel light from its direction at the
  world's clock time, and its sky light added to the room light, occluded likewise;
* every photoresistor weights light by ``max(0, n·l)`` (Lambert), ``n`` its own direction.

A :class:`~vmcbraid.twin.world.World` keeps the :class:`Rays` of its photoresistors and
asks here for their light after a change; this module keeps no state of its own.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from ..model.geometry import shade_axes
from .environment import Environment, Shade

try:  # the ufunc behind np.clip, without its Python wrapper (a plant's arrays are small: calls cost)
    from numpy._core.umath import clip  # type: ignore[attr-defined]  # numpy's stubs omit the ufunc
except ImportError:  # numpy 1.x
    from numpy.core.umath import clip  # type: ignore[no-redef]  # the same ufunc, by its 1.x path


def sum_last(x: np.ndarray) -> np.ndarray:
    """``np.add.reduce(x, axis=-1)``, the same numbers, faster when the last axis is short (a
    leaf's 4 photoresistors, a few free leaves): numpy adds fewer than 8 numbers one after
    another, as this does column by column (from 8 on it adds in pairs: then numpy's own);
    reducing a short axis row by row costs numpy 20 ns a row."""
    n = x.shape[-1]
    if n >= 8 or n == 0:
        return np.add.reduce(x, axis=-1)
    out = x[..., 0].copy()
    for j in range(1, n):
        out += x[..., j]
    return out


def max_last(x: np.ndarray) -> np.ndarray:
    """``np.maximum.reduce(x, axis=-1)`` column by column (exact in any order; see :func:`sum_last`)."""
    out = x[..., 0].copy()
    for j in range(1, x.shape[-1]):
        np.maximum(out, x[..., j], out=out)
    return out


def _append_rows(buffers: dict[str, np.ndarray], name: str, view: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """``view`` followed by ``rows``: written after ``view`` into its buffer (kept in
    ``buffers[name]``) when that has room, into a new buffer of twice the size when not, so
    that adding a module copies only its own rows."""
    n, m = len(view), len(rows)
    buf = buffers.get(name)
    if buf is None or view.base is not buf or len(buf) < n + m:
        buf = np.empty((max(2 * (n + m), 16), *rows.shape[1:]), dtype=rows.dtype)
        buf[:n] = view
        buffers[name] = buf
    buf[n : n + m] = rows
    return buf[: n + m]


@dataclass(slots=True)
class Rays:
    """Per photoresistor ``p`` and ray ``k`` (room-light directions, the sun, then lamps): the ray
    ``start[p] + t·D[p, k]`` (t in 0..1), the light it brings when no tube blocks it, and
    whether one does. A photoresistor's light is the sum over its unblocked rays."""

    start: np.ndarray
    D: np.ndarray
    term: np.ndarray
    blocked: np.ndarray
    own: np.ndarray
    dd: np.ndarray
    """``|D[p, k]|²``."""
    nrm: np.ndarray
    """Each photoresistor's direction."""
    sky_base: np.ndarray
    """The room light's rays' light per unit of room light (when there is room light: the
    first columns; a move of the sun changes only their scale and the sun's own column)."""
    has_sun: bool
    tubes: Tubes
    _buffers: dict[str, np.ndarray] = field(default_factory=dict)

    ROWS = ("start", "D", "term", "blocked", "own", "dd", "nrm", "sky_base")

    def copy(self) -> Rays:
        """Rays of their own with the same values (a world's copy changes them in place)."""
        return Rays(
            self.start.copy(),
            self.D.copy(),
            self.term.copy(),
            self.blocked.copy(),
            self.own.copy(),
            self.dd.copy(),
            nrm=self.nrm.copy(),
            sky_base=self.sky_base.copy(),
            has_sun=self.has_sun,
            tubes=self.tubes.copy(),
        )

    def extend(self, new: Rays) -> None:
        """Add ``new``'s photoresistors after these (in place)."""
        for name in self.ROWS:
            setattr(self, name, _append_rows(self._buffers, name, getattr(self, name), getattr(new, name)))


@dataclass(slots=True)
class Tubes:
    """The structure's tubes (each module's stem and two arms, consecutive) as segments
    ``a + t·E`` (t in 0..1) of radius ``√r2``, with the bounding sphere of each (centre
    ``mid``, ``|mid|²`` and the squared radius ``lim``, a little generous)."""

    a: np.ndarray
    E: np.ndarray
    ee: np.ndarray
    r2: np.ndarray
    mid: np.ndarray
    mm: np.ndarray
    lim: np.ndarray
    _buffers: dict[str, np.ndarray] = field(default_factory=dict)

    FIELDS = ("a", "E", "ee", "r2", "mid", "mm", "lim")

    @classmethod
    def of(cls, seg_a: np.ndarray, seg_b: np.ndarray, radii: np.ndarray) -> Tubes:
        E = seg_b - seg_a
        ee = np.einsum("ij,ij->i", E, E)
        mid = seg_a + 0.5 * E
        reach = 0.5 * np.sqrt(ee) + radii
        return cls(
            seg_a, E, ee, radii * radii, mid, np.einsum("ij,ij->i", mid, mid), reach * reach * (1.0 + 1e-9) + 1e-12
        )

    def __len__(self) -> int:
        return len(self.a)

    def copy(self) -> Tubes:
        """The same tubes, extended on their own from now on (the arrays are never changed in place)."""
        return Tubes(*(getattr(self, name) for name in self.FIELDS))

    def extend(self, other: Tubes) -> None:
        """Add ``other``'s tubes after these (in place)."""
        for name in self.FIELDS:
            setattr(self, name, _append_rows(self._buffers, name, getattr(self, name), getattr(other, name)))


def _sky_directions() -> tuple[np.ndarray, np.ndarray]:
    """Directions of the ambient light and their weights (ceiling brighter than floor)."""
    dirs = []
    weights = []
    for elev, n, weight in ((90.0, 1, 1.0), (50.0, 6, 1.0), (15.0, 8, 0.8), (-30.0, 6, 0.25)):
        for k in range(n):
            az = math.radians(360.0 * k / n + (30.0 if elev == 50.0 else 0.0))
            e = math.radians(elev)
            dirs.append((math.cos(e) * math.cos(az), math.cos(e) * math.sin(az), math.sin(e)))
            weights.append(weight)
    d = np.array(dirs)
    w = np.array(weights)
    # normalise: a photoresistor facing straight up in the open sees exactly `ambient`
    w = w / float(np.sum(w * np.maximum(0.0, d[:, 2])))
    return d, w


SKY_DIRECTIONS, SKY_WEIGHTS = _sky_directions()
AMBIENT_RAY_LENGTH = 20.0
"""Metres along which an ambient (or sun) ray can be blocked."""
_SKY_RAYS = SKY_DIRECTIONS * AMBIENT_RAY_LENGTH
_SKY_RAYS.flags.writeable = False
_OPEN = 1.0
"""The shades' visibility when there are none."""


@lru_cache(maxsize=64)
def _sky_rays(P: int) -> np.ndarray:
    """The room light's rays of ``P`` photoresistors, ``(P, K, 3)`` (one read-only array)."""
    return np.broadcast_to(_SKY_RAYS, (P, *_SKY_RAYS.shape))


@lru_cache(maxsize=64)
def _unit(direction: tuple[float, ...]) -> np.ndarray | None:
    """``direction`` divided by its length (None: of length 0)."""
    d = np.asarray(direction, dtype=float)
    dn = np.linalg.norm(d)
    if dn == 0.0:
        return None
    u = d / dn
    u.flags.writeable = False
    return u


def rays_of(
    environment: Environment, sun_time: float, pos: np.ndarray, nrm: np.ndarray, own: np.ndarray, tubes: Tubes
) -> Rays:
    """Every ray that brings light to the photoresistors at ``pos`` facing ``nrm``: the
    room light's directions (with the sun's sky light), the sun, then the lamps; each with
    its contribution when no tube is in the way (Lambert, beam, distance and shades
    included), with ``tubes`` (they are not tested here). The sun stands where it stands at
    ``sun_time`` (seconds; the same for every ray of one refresh: a move of the sun recomputes them all)."""
    env = environment
    P = len(pos)
    starts, terms = [], []
    ambient, direct = env.ambient, 0.0
    if env.sun is not None:
        sun_dir, direct, sky = env.sun.light(sun_time)
        ambient += sky
    if ambient > 0.0:
        lam = np.maximum(0.0, nrm @ SKY_DIRECTIONS.T)  # (P, K)
        D = _sky_rays(P)
        vis = parallel_visibility(env.shades.values(), pos, _SKY_RAYS)
        if vis is not _OPEN:  # (times 1 changes nothing)
            lam = lam * vis
        starts.append(D)
        sky_base = lam * SKY_WEIGHTS[None, :]
        terms.append(ambient * sky_base)
    else:
        sky_base = np.zeros((P, 0))
    if direct > 0.0:  # parallel rays from the sun's direction
        D, term = sun_rays(env.shades.values(), pos, nrm, sun_dir, direct)
        starts.append(D)
        terms.append(term)
    lamps = [lp for lp in env.lamps.values() if lp.on and lp.intensity > 0.0]
    if lamps:
        lp_pos = np.array([lp.position for lp in lamps], dtype=float)  # (L, 3)
        L = lp_pos[None, :, :] - pos[:, None, :]  # (P, L, 3)
        r = np.maximum(np.sqrt(np.add.reduce(L * L, axis=2)), 0.05)  # np.linalg.norm's own arithmetic
        ldir = L / r[:, :, None]
        lam = np.maximum(0.0, np.einsum("pk,plk->pl", nrm, ldir))
        beam = np.ones(lam.shape)
        for j, lp in enumerate(lamps):
            if lp.beam_width >= 360.0:
                continue
            axis = _unit(tuple(lp.direction))
            if axis is None:
                continue
            cosg = clip(-(ldir[:, j, :] @ axis), -1.0, 1.0)
            gamma = np.degrees(np.arccos(cosg))
            beam[:, j] = np.power(2.0, -((2.0 * gamma / max(lp.beam_width, 1e-6)) ** 2))
        intensity = np.array([lp.intensity for lp in lamps])
        vis = shade_visibility(env.shades.values(), pos, L)
        light = intensity[None, :] * beam * lam
        if vis is not _OPEN:
            light = light * vis
        starts.append(L)
        terms.append(light / (r * r))
    if not terms:
        D = np.zeros((P, 0, 3))
        term = np.zeros((P, 0))
    else:
        D = np.concatenate(starts, axis=1)
        term = np.concatenate(terms, axis=1)
    D = np.ascontiguousarray(D)
    return Rays(
        start=pos,
        D=D,
        term=term,
        blocked=np.zeros(term.shape, dtype=bool),
        own=own,
        dd=np.einsum("pkc,pkc->pk", D, D),
        nrm=nrm,
        sky_base=sky_base,
        has_sun=direct > 0.0,
        tubes=tubes,
    )


def sun_rays(
    shades: Iterable[Shade], pos: np.ndarray, nrm: np.ndarray, sun_dir: np.ndarray, direct: float
) -> tuple[np.ndarray, np.ndarray]:
    """The sun's ray of each photoresistor, ``(P, 1, 3)``, and the light it brings, ``(P, 1)``."""
    lam = np.maximum(0.0, nrm @ np.asarray(sun_dir, dtype=float))[:, None]  # (P, 1)
    ray = np.asarray(sun_dir, dtype=float)[None, :] * AMBIENT_RAY_LENGTH
    D = np.broadcast_to(ray[None], (len(pos), 1, 3))
    return D, direct * lam * parallel_visibility(shades, pos, ray)


def move_sun(rays: Rays | None, environment: Environment, sun_time: float, self_shading: bool) -> bool:
    """Bring ``rays`` (in place) to the sun at ``sun_time`` when the sun alone moved on, without
    recomputing the rest: the room
    light's rays scaled to the new sky light, the sun's own rays anew (Lambert, shades,
    tubes). The same light as a full recomputation (``tests/test_grow.py``). False when
    the rays are not the same kind as before (the sun rose or set): recompute all."""
    env = environment
    if rays is None or env.sun is None:
        return False
    sun_dir, direct, sky = env.sun.light(sun_time)
    ambient = env.ambient + sky
    ks = rays.sky_base.shape[1]
    if (ambient > 0.0) != (ks > 0) or (direct > 0.0) != rays.has_sun:
        return False
    if ks:
        rays.term[:, :ks] = ambient * rays.sky_base
    if rays.has_sun:
        D, term = sun_rays(env.shades.values(), rays.start, rays.nrm, sun_dir, direct)
        rays.D[:, ks] = D[:, 0]
        rays.dd[:, ks] = np.einsum("pkc,pkc->pk", D, D)[:, 0]
        rays.term[:, ks] = term[:, 0]
        rays.blocked[:, ks] = False
        if self_shading and len(rays.tubes):
            rays.blocked[:, ks] = _rays_hit_tubes(
                rays.start, rays.D[:, ks : ks + 1], rays.dd[:, ks : ks + 1], rays.own, rays.tubes, term > 0.0
            )[:, 0]
    return True


def lights_with_sun_at(
    rays: Rays | None, environment: Environment, sun_times: list[float], self_shading: bool
) -> np.ndarray | None:
    """Each photoresistor's light, ``(T, modules, 2, 4)``, with the sun where it stands at each
    of ``sun_times`` and everything else as ``rays`` hold it — what :func:`move_sun` and
    :func:`light_of` give moment after moment, computed for all the moments at once, with
    ``rays`` left as they are. When the kind of rays changes on the way (the sun rises or
    sets) only the moments before are computed (fewer rows); None when that is the first."""
    env = environment
    if rays is None or env.sun is None or not sun_times:
        return None
    ks = rays.sky_base.shape[1]
    lights = []
    for t in sun_times:
        light = env.sun.light(t)
        if (env.ambient + light[2] > 0.0) != (ks > 0) or (light[1] > 0.0) != rays.has_sun:
            break
        lights.append(light)
    if not lights:
        return None
    T = len(lights)
    term = np.repeat(rays.term[None], T, axis=0)  # (T, P, K)
    blocked = np.repeat(rays.blocked[None], T, axis=0)
    if ks:
        ambient = np.array([env.ambient + sky for _, _, sky in lights])
        np.multiply(ambient[:, None, None], rays.sky_base[None], out=term[:, :, :ks])
    if rays.has_sun:
        dirs = np.array([d for d, _, _ in lights], dtype=float)  # (T, 3)
        direct = np.array([x for _, x, _ in lights])
        P = len(rays.start)
        lam = np.maximum(0.0, rays.nrm @ dirs.T)  # (P, T)
        ray = dirs * AMBIENT_RAY_LENGTH
        D = np.ascontiguousarray(np.broadcast_to(ray[None], (P, T, 3)))
        sun = direct[None, :] * lam * parallel_visibility(env.shades.values(), rays.start, ray)
        term[:, :, ks] = sun.T
        if self_shading and len(rays.tubes):
            dd = np.einsum("pkc,pkc->pk", D, D)
            blocked[:, :, ks] = _rays_hit_tubes(rays.start, D, dd, rays.own, rays.tubes, sun > 0.0).T
        else:
            blocked[:, :, ks] = False
    total = np.where(blocked, 0.0, term).sum(axis=2)
    return np.maximum(total, 0.0).reshape(T, -1, 2, 4)


def shade_visibility(shades: Iterable[Shade], start: np.ndarray, D: np.ndarray) -> np.ndarray | float:
    """Fraction (0..1) of light passing the shades along ``start[p] + t·D[p, k]``, ``(P, K)``
    (every shade at once; 1.0 without shades)."""
    shades = tuple(shades)
    if not shades:
        return _OPEN
    n, c, u, v, hu, hv, transmit = _shade_frames(
        tuple((tuple(sh.center), tuple(sh.normal), tuple(sh.size), float(sh.opacity)) for sh in shades)
    )
    denom = D @ n.T  # (P, K, S)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.einsum("psk,sk->ps", c[None, :, :] - start[:, None, :], n)[:, None, :] / denom
    hit = (np.abs(denom) > 1e-12) & (t > 1e-9) & (t <= 1.0)
    H = start[:, None, None, :] + D[:, :, None, :] * np.where(hit, t, 0.0)[..., None] - c  # (P, K, S, 3)
    inside = (np.abs(np.einsum("pksj,sj->pks", H, u)) <= hu) & (np.abs(np.einsum("pksj,sj->pks", H, v)) <= hv)
    return np.where(hit & inside, transmit, 1.0).prod(axis=2)


def parallel_visibility(shades: Iterable[Shade], start: np.ndarray, D: np.ndarray) -> np.ndarray | float:
    """:func:`shade_visibility` of rays that are the same for every photoresistor (the sun's,
    the room light's directions): ``start[p] + t·D[k]``, ``D`` ``(K, 3)``, ``(P, K)``. Each
    number is worked out on its own, elementwise (the dot products written out), so a ray's
    visibility is the same whichever other rays and moments are computed with it; the plane
    crossing projected onto each shade's axes as ``th·(D·u) − (c − start)·u``, without the
    ``(P, K, S, 3)`` crossing points."""
    shades = tuple(shades)
    if not shades:
        return _OPEN
    n, c, u, v, hu, hv, transmit = _shade_frames(
        tuple((tuple(sh.center), tuple(sh.normal), tuple(sh.size), float(sh.opacity)) for sh in shades)
    )
    D = D.reshape(-1, 1, 3)
    w = c[None, :, :] - start[:, None, :]  # (P, S, 3)

    def dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:  # over the last axis, written out
        return a[..., 0] * b[:, 0] + a[..., 1] * b[:, 1] + a[..., 2] * b[:, 2]

    denom = dot(D, n)  # (K, S)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = dot(w, n)[:, None, :] / denom  # (P, K, S)
    hit = (np.abs(denom) > 1e-12) & (t > 1e-9) & (t <= 1.0)
    th = np.where(hit, t, 0.0)
    inside = (np.abs(th * dot(D, u) - dot(w, u)[:, None, :]) <= hu) & (
        np.abs(th * dot(D, v) - dot(w, v)[:, None, :]) <= hv
    )
    return np.where(hit & inside, transmit, 1.0).prod(axis=2)


def add_sensors(
    rays: Rays | None,
    pos: np.ndarray,
    nrm: np.ndarray,
    own: np.ndarray,
    segs: tuple[np.ndarray, np.ndarray, np.ndarray],
    environment: Environment,
    sun_time: float,
    self_shading: bool,
    before: Rays | None = None,
) -> Rays:
    """The rays of the photoresistors so far (``rays``; None: none yet) and of new ones at
    ``pos`` facing ``nrm`` (each with its own arm ``own``, an index into the tubes), with the
    new modules' tubes ``segs`` (starts, ends, radii) casting shadows: the new sensors' rays
    are tested against every tube, and of the old ones only those that pass near the new tubes.

    ``before``: the rays of the last refresh, when this one recomputes every module (``rays``
    None). A ray with the same start, direction, own arm and tubes as then is blocked as it
    was, if it was tested then (it brought light): only the rays that changed are tested
    again (a lamp that moved, a shade, the room light switched on), and the light is the same
    as a recomputation's to the last bit."""
    n = len(segs[0]) // 3
    tubes = Tubes.of(*segs)
    new = rays_of(environment, sun_time, pos, nrm, own, tubes)
    if rays is None:
        rays = new
        known = _known_blocked(before, rays)  # the same geometry as before: only changed rays are tested
        needed = rays.term > 0.0
        if known is not None:
            needed &= ~known[0]
    else:
        known = None
        lo = len(rays.start)
        # the sensors there before: only their lit rays that pass the new tubes' bounding
        # sphere can fall into the new shadows (still unblocked, they missed every older tube)
        passing = (rays.term > 0.0) & ~rays.blocked
        if self_shading and n:
            passing &= _rays_near_sphere(rays.start, rays.D, rays.dd, *_enclosing_sphere(tubes))
        rays.tubes.extend(tubes)
        rays.extend(new)
        needed = np.empty(rays.term.shape, dtype=bool)
        needed[:lo] = passing
        needed[lo:] = new.term > 0.0
    if self_shading and n and len(rays.tubes):
        # the new sensors' rays and those old ones against every tube (their own arm excepted)
        rays.blocked |= _rays_hit_tubes(rays.start, rays.D, rays.dd, rays.own, rays.tubes, needed)
        if known is not None:
            rays.blocked |= known[1]
    return rays


def light_of(rays: Rays) -> np.ndarray:
    """Each photoresistor's light, the sum over its unblocked rays, as ``(modules, 2, 4)``."""
    total = np.where(rays.blocked, 0.0, rays.term).sum(axis=1)
    return np.maximum(total, 0.0).reshape(-1, 2, 4)


@lru_cache(maxsize=256)
def _shade_frames(
    shades: tuple[tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...], float], ...],
) -> tuple[np.ndarray, ...]:
    """Per shade (centre, normal, size, opacity): its unit normal, centre, in-plane axes
    (v as near "up" as the plane allows), half sizes and the light it lets through."""
    out: list[list[object]] = [[], [], [], [], [], [], []]
    for center, normal, size, opacity in shades:
        n, u_axis, v_axis = shade_axes(normal)
        for lst, x in zip(
            out, (n, np.asarray(center, dtype=float), u_axis, v_axis, size[0] / 2, size[1] / 2, 1.0 - opacity)
        ):
            lst.append(x)
    return tuple(np.array(x) for x in out)


def _enclosing_sphere(tubes: Tubes) -> tuple[np.ndarray, float]:
    """A sphere around every one of ``tubes``' bounding spheres (centre, squared radius, a
    little generous): a ray that misses it misses all of them."""
    c = np.add.reduce(tubes.mid, axis=0) / len(tubes)
    off = tubes.mid - c
    reach = np.sqrt(_dot(off, off)) + np.sqrt(tubes.lim)
    r = float(np.maximum.reduce(reach)) * (1.0 + 1e-6) + 1e-9
    return c, r * r


def _rays_near_sphere(start: np.ndarray, D: np.ndarray, dd: np.ndarray, centre: np.ndarray, r2: float) -> np.ndarray:
    """Whether each ray ``start[p] + t·D[p, k]`` (t in 0..1, ``dd = |D|²``) passes within
    ``√r2`` of ``centre``, ``(P, K)``."""
    w = centre - start  # (P, 3)
    along = (D @ w[:, :, None])[..., 0]
    dk = np.maximum(dd, 1e-12)
    t = clip(along / dk, 0.0, 1.0)
    return np.einsum("pc,pc->p", w, w)[:, None] - t * (2.0 * along - t * dk) < r2


def _known_blocked(before: Rays | None, rays: Rays) -> tuple[np.ndarray, np.ndarray] | None:
    """Which of ``rays`` were tested against the same tubes in ``before`` (the same
    photoresistor start, own arm and ray, and the ray brought light then) and whether each
    was blocked, ``(P, K)`` each; None when the sensors or the tubes are not the same."""
    if before is None or before.D.shape != rays.D.shape or len(before.tubes) != len(rays.tubes):
        return None
    t0, t1 = before.tubes, rays.tubes
    if not (
        np.array_equal(before.start, rays.start)
        and np.array_equal(before.own, rays.own)
        and np.array_equal(t0.a, t1.a)
        and np.array_equal(t0.E, t1.E)
        and np.array_equal(t0.r2, t1.r2)
    ):
        return None
    tested = (before.D == rays.D).all(axis=2) & (before.term > 0.0)
    return tested, before.blocked & tested


def _nonzero2(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``mask.nonzero()`` of a 2-D array, by way of the flat indices (several times faster
    for a few hits in a small array)."""
    cols = max(mask.shape[1], 1)
    flat = mask.ravel().nonzero()[0]
    rows = flat // cols
    return rows, flat - rows * cols


def _dot(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Row-wise dot products of ``(M, 3)`` arrays."""
    return np.einsum("ij,ij->i", u, v)


def _rays_hit_tubes(
    start: np.ndarray,
    D: np.ndarray,
    dd: np.ndarray,
    own: np.ndarray,
    tubes: Tubes,
    needed: np.ndarray,
    chunk: int = 1_000_000,
) -> np.ndarray:
    """For each ray ``start[p] + t·D[p, k]`` (t in 0..1, ``dd = |D|²``) with ``needed[p, k]``,
    whether it passes closer than a tube's radius to any of ``tubes`` other than the
    photoresistor's own arm ``own[p]`` (an index into ``tubes``, or −1).

    Only the pairs where the ray passes a tube's bounding sphere are measured exactly (the
    segment distance decides). Both passes are a fixed number of array operations,
    whatever the numbers of rays and tubes: for a plant's few hundred rays what costs time
    is the number of numpy calls, not their size."""
    P, K = D.shape[:2]
    out = np.zeros((P, K), dtype=bool)
    S = len(tubes)
    pi, ki = _nonzero2(needed)
    if S == 0 or len(pi) == 0:
        return out
    step = max(1, chunk // S)
    for lo in range(0, len(pi), step):
        p, k = pi[lo : lo + step], ki[lo : lo + step]
        q, d, dk = start[p], D[p, k], np.maximum(dd[p, k], 1e-12)[:, None]
        # distance² from each sphere's centre to the ray segment, (m, S)
        along = d @ tubes.mid.T - _dot(d, q)[:, None]
        t = clip(along / dk, 0.0, 1.0)
        d2 = (tubes.mm - 2.0 * (q @ tubes.mid.T)) + (_dot(q, q)[:, None] - t * (2.0 * along - t * dk))
        near = d2 < tubes.lim
        mine = (own[p] >= 0).nonzero()[0]
        near[mine, own[p[mine]]] = False
        a, sg = _nonzero2(near)
        if len(a) == 0:
            continue
        hit = _segment_distance2(q[a], d[a], tubes.a[sg], tubes.E[sg], dk[a, 0], tubes.ee[sg]) < tubes.r2[sg]
        out[p[a[hit]], k[a[hit]]] = True
    return out


def _segment_distance2(
    p: np.ndarray,
    d1: np.ndarray,
    q: np.ndarray,
    d2: np.ndarray,
    a: np.ndarray | None = None,
    e: np.ndarray | None = None,
) -> np.ndarray:
    """Squared distance between segments ``p + s·d1`` and ``q + t·d2`` (s, t in 0..1), ``(M, 3)``
    each; ``a`` and ``e`` are ``|d1|²`` and ``|d2|²`` if known."""
    r = p - q
    a = _dot(d1, d1) if a is None else a
    e = _dot(d2, d2) if e is None else e
    f = _dot(d2, r)
    c = _dot(d1, r)
    b = _dot(d1, d2)
    denom = a * e - b * b
    s = clip(np.divide(b * f - c * e, denom, out=np.zeros(denom.shape), where=denom > 1e-12), 0.0, 1.0)
    bsf = b * s + f
    t = np.divide(bsf, e, out=bsf, where=e > 1e-12)
    t_cl = clip(t, 0.0, 1.0)
    redo = t != t_cl
    if redo.any():
        tbc = t_cl * b - c
        s = np.where(redo, clip(np.divide(tbc, a, out=tbc, where=a > 1e-12), 0.0, 1.0), s)
    diff = r + d1 * s[:, None] - d2 * t_cl[:, None]
    return _dot(diff, diff)
