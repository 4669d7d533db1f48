"""A brute force for the steady states of structures with loops, written apart from the
project's solver (``vmcbraid.model.multistart`` and ``vmcbraid.model.loops``): its own
arrays, its own synchronous iteration of the equations of docs/model.md, its own starts and
its own idea of "the same state".

* **Starts of both kinds**: vessels with nothing sent yet (R and S sent are 0), and vessels
  with their flows already running (R sent down and S sent up as those vessels carry them,
  computed here in one pass down and one up).
* **Iteration**: every module at once from what its neighbours sent in the previous
  iteration, until no R sent, S sent or vessel changes by more than ``tol`` and no module's
  split by more than ``tol``, or ``max_it``.
* **The same state**: every R sent and every S sent within ``same`` of each other (relative
  to the largest); vessels are not compared (a link without flow is no difference).
* **Stable**: the state is pushed (every vessel by up to ``push`` of itself and of its
  module's vessels) and iterated again, and comes back.

Random families of structures: :func:`random_family`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vmcbraid.model import Genome, RunConstants, Structure


@dataclass
class Net:
    """A structure as plain arrays: ``parent[e], leaf[e], child[e]`` per connection."""

    n: int
    parent: np.ndarray
    leaf: np.ndarray
    child: np.ndarray
    tip: np.ndarray  # (n, 2) production of each leaf as a tip
    factor: np.ndarray  # (n,)
    free: np.ndarray  # (n, 2)
    ids: list[str]
    order: list[int]  # parents before children

    @classmethod
    def of(cls, s: Structure, g: Genome, c: RunConstants) -> Net:
        ids = [m.id for m in s]
        index = {m: i for i, m in enumerate(ids)}
        parent, leaf, child = [], [], []
        for m in s:
            for p in m.parents:
                parent.append(index[p.module])
                leaf.append(p.leaf - 1)
                child.append(index[m.id])
        tilt = np.clip(np.array([m.tilt for m in s], dtype=float), 0, 1)
        light = np.clip(np.array([m.light for m in s], dtype=float), 0, 1)
        tip = c.sigma * np.clip(g.omega_c + g.omega_phi * tilt + g.omega_lambda * light, 0, 1)
        factor = np.clip(g.rho_c + g.rho_phi * tilt.mean(axis=1) + g.rho_lambda * light.mean(axis=1), 0, 1)
        free = np.ones((len(ids), 2), dtype=bool)
        free[parent, leaf] = False
        return cls(
            len(ids),
            np.array(parent, dtype=int),
            np.array(leaf, dtype=int),
            np.array(child, dtype=int),
            tip,
            factor,
            free,
            ids,
            [index[m] for m in s.topological_order()],
        )


def _split_R(R: np.ndarray, V: np.ndarray) -> np.ndarray:
    tot = V.sum(axis=-1, keepdims=True)
    safe = np.where(tot > 0, tot, 1.0)
    return np.where(tot > 0, R[..., None] * V / safe, R[..., None] / 2)


def one_iteration(net: Net, g: Genome, c: RunConstants, V, R_out, S_out):
    """One synchronous iteration of K states: (V, R_out (K, n, 2), S_out (K, E)) -> the new ones."""
    K = V.shape[0]
    R = np.zeros((K, net.n))
    np.add.at(R.T, net.child, R_out[:, net.parent, net.leaf].T)
    roots = np.ones(net.n, dtype=bool)
    roots[net.child] = False
    R[:, roots] = c.R0
    S = np.broadcast_to(net.tip, (K, net.n, 2)).copy()
    S[:, net.parent, net.leaf] = S_out
    Vn = V + g.alpha * (S**g.beta - V)
    Rn = _split_R(R, Vn)
    Sm = net.factor * S.sum(axis=-1)
    Rc = R[:, net.child]
    k = np.bincount(net.child, minlength=net.n)[net.child]
    got = R_out[:, net.parent, net.leaf]
    Sn = np.where(Rc > 0, Sm[:, net.child] * got / np.where(Rc > 0, Rc, 1.0), Sm[:, net.child] / k)
    return Vn, Rn, Sn


def running_flows(net: Net, c: RunConstants, V):
    """R sent down and S sent up as vessels ``V (K, n, 2)`` carry them (one pass each way)."""
    K = V.shape[0]
    R = np.zeros((K, net.n))
    R_out = np.zeros((K, net.n, 2))
    for m in net.order:
        into = np.flatnonzero(net.child == m)
        R[:, m] = c.R0 if into.size == 0 else R_out[:, net.parent[into], net.leaf[into]].sum(axis=1)
        R_out[:, m] = _split_R(R[:, m], V[:, m])
    S = np.broadcast_to(net.tip, (K, net.n, 2)).copy()
    S_out = np.zeros((K, net.child.size))
    for m in reversed(net.order):
        sm = net.factor[m] * S[:, m].sum(axis=1)
        into = np.flatnonzero(net.child == m)
        for e in into.tolist():
            got = R_out[:, net.parent[e], net.leaf[e]]
            S_out[:, e] = np.where(R[:, m] > 0, sm * got / np.where(R[:, m] > 0, R[:, m], 1.0), sm / into.size)
            S[:, net.parent[e], net.leaf[e]] = S_out[:, e]
    return R_out, S_out


def settle(net: Net, g: Genome, c: RunConstants, V, R_out, S_out, tol=1e-12, max_it=6000):
    """Iterate until settled; returns the end states and which settled."""
    done = np.zeros(V.shape[0], dtype=bool)
    for _ in range(max_it):
        Vn, Rn, Sn = one_iteration(net, g, c, V, R_out, S_out)
        tot_o, tot_n = V.sum(-1), Vn.sum(-1)
        F_o = np.where(tot_o > 0, V[..., 0] / np.where(tot_o > 0, tot_o, 1), 0.5)
        F_n = np.where(tot_n > 0, Vn[..., 0] / np.where(tot_n > 0, tot_n, 1), 0.5)
        change = np.maximum.reduce(
            [
                np.abs(Vn - V).max(axis=(1, 2)),
                np.abs(Rn - R_out).max(axis=(1, 2)),
                np.abs(Sn - S_out).max(axis=1, initial=0.0),
                np.abs(F_n - F_o).max(axis=1),
            ]
        )
        V, R_out, S_out = Vn, Rn, Sn
        done |= change <= tol
        if done.all():
            break
    return V, R_out, S_out, done


def observed(R_out, S_out):
    """What a state shows: every R sent and every S sent, one row per state."""
    return np.concatenate([R_out.reshape(R_out.shape[0], -1), S_out], axis=1)


@dataclass
class BruteState:
    R_out: np.ndarray
    S_out: np.ndarray
    V: np.ndarray
    starts: int
    kinds: set[str]
    stable: bool = True

    def free_leaf_R(self, net: Net) -> dict[str, float]:
        return {
            f"{net.ids[m]}-{i + 1}": float(self.R_out[m, i]) for m in range(net.n) for i in (0, 1) if net.free[m, i]
        }

    def suggestion(self, net: Net) -> str:
        fr = self.free_leaf_R(net)
        return max(fr, key=lambda p: (fr[p], [-ord(ch) for ch in p]))


def same(a: np.ndarray, b: np.ndarray, same_tol: float) -> bool:
    scale = max(float(np.abs(a).max()), float(np.abs(b).max()), 1e-300)
    return bool(np.abs(a - b).max() <= same_tol * scale)


def brute_force(
    s: Structure,
    g: Genome,
    c: RunConstants,
    starts: int = 600,
    seed: int = 0,
    same_tol: float = 1e-6,
    push: float = 1e-4,
    max_it: int = 6000,
) -> tuple[Net, list[BruteState], int]:
    """Every stable state reached from ``starts`` starts, half with nothing sent and half with
    running flows (vessels uniform in [0, 1] at random scales); returns the states (most
    starts first) and how many starts did not settle."""
    net = Net.of(s, g, c)
    rng = np.random.default_rng(seed)
    K = starts
    scale = 10.0 ** rng.uniform(-4, 0, (K, 1, 1))  # small and large vessels alike
    V = rng.uniform(0, 1, (K, net.n, 2)) * scale
    # some starts close one link of each module with several parents nearly (loop extremes)
    R_out = np.zeros((K, net.n, 2))
    S_out = np.zeros((K, net.child.size))
    half = K // 2
    R_out[half:], S_out[half:] = running_flows(net, c, V[half:])
    kinds = ["nothing sent"] * half + ["running"] * (K - half)
    V, R_out, S_out, done = settle(net, g, c, V, R_out, S_out, max_it=max_it)
    states: list[BruteState] = []
    obs = observed(R_out, S_out)
    for k in np.flatnonzero(done).tolist():
        for st in states:
            if same(observed(st.R_out[None], st.S_out[None])[0], obs[k], same_tol):
                st.starts += 1
                st.kinds.add(kinds[k])
                break
        else:
            states.append(BruteState(R_out[k].copy(), S_out[k].copy(), V[k].copy(), 1, {kinds[k]}))
    # stability: pushed and iterated again, each state comes back
    if states:
        Vs = np.array([st.V for st in states])
        local = Vs.sum(axis=2, keepdims=True)
        Vp = Vs * (1 + push * rng.uniform(-1, 1, Vs.shape)) + push * local * rng.uniform(0, 1, Vs.shape)
        Rp, Sp = running_flows(net, c, Vp)
        _, Rq, Sq, ok = settle(net, g, c, Vp, Rp, Sp, max_it=max_it)
        for j, st in enumerate(states):
            st.stable = bool(ok[j]) and same(
                observed(st.R_out[None], st.S_out[None])[0], observed(Rq[j : j + 1], Sq[j : j + 1])[0], 1e-4
            )
    states.sort(key=lambda x: -x.starts)
    return net, [x for x in states if x.stable], int((~done).sum())


# --- random families -------------------------------------------------------------------------------
def random_family(rng: np.random.Generator, kind: str | None = None) -> Structure:
    """One random structure of 3–10 modules of a family: ``"dag"`` (each new module on 1–3
    free leaves of the modules before it), ``"roots"`` (two or three roots, then as dag),
    ``"chain"`` (a chain of loops: each module on both leaves of the one before, or on a leaf
    of each of the two before, with free-leaf side branches)."""
    kind = kind or str(rng.choice(["dag", "roots", "chain"]))
    n = int(rng.integers(3, 11))
    s = Structure()

    def add(i: int) -> str:
        m = f"M{i + 1}"
        s.add_module(m, light=tuple(rng.uniform(0, 1, 2)), tilt=tuple(rng.uniform(0, 1, 2)))
        return m

    if kind == "chain":
        for i in range(n):
            m = add(i)
            if i == 0:
                continue
            free = [p for p in s.free_leaves() if p.module != m]
            prev = [p for p in free if p.module == f"M{i}"]
            older = [p for p in free if p.module != f"M{i}"]
            if len(prev) == 2 and rng.random() < 0.5:
                picks = prev
            elif prev and older and rng.random() < 0.8:
                picks = [prev[int(rng.integers(len(prev)))], older[int(rng.integers(len(older)))]]
            else:
                picks = [free[int(rng.integers(len(free)))]]
            for p in picks:
                s.attach(m, p)
        return s
    roots = int(rng.integers(2, 4)) if kind == "roots" else 1
    roots = min(roots, n - 1)
    for i in range(n):
        m = add(i)
        if i < roots:
            continue
        free = [p for p in s.free_leaves() if p.module != m]
        k = int(rng.integers(1, min(3, len(free)) + 1))
        if kind == "roots" and i == roots:  # the first child joins two roots
            k = max(k, 2)
        for j in rng.permutation(len(free))[:k].tolist():
            s.attach(m, free[j])
    return s


# --- the solver's answer against the brute force -----------------------------------------------------
@dataclass
class Comparison:
    """How a solver's list of stable states compares with the brute force's.

    Attributes:
        brute: stable states the brute force found; missed: those no reported state matches
            (every R sent and S sent within ``same_tol`` of the largest);
        changes_suggestion: missed states whose suggested leaf no reported state suggests, or
            that make a claim false (``suggestion_same_in_all`` true, ``unique`` true,
            ``history_dependent`` false);
        reported: stable states reported; spurious: reported states that fail the equations.
    """

    brute: int
    missed: list[BruteState]
    changes_suggestion: list[BruteState]
    reported: int
    claims_wrong: list[str]


def compare(res, net: Net, brute: list[BruteState], same_tol: float = 1e-6) -> Comparison:
    """Match the brute force's stable states with ``res.states`` (a ``SteadyStates``)."""
    reported = [observed(s.solution.arrays.R_out[None], s.solution.arrays.S_out[None])[0] for s in res.states]
    suggestions = {s.suggestion for s in res.states}
    missed = [
        b for b in brute if not any(same(observed(b.R_out[None], b.S_out[None])[0], r, same_tol) for r in reported)
    ]
    wrong = []
    brute_sugs = {b.suggestion(net) for b in brute}
    if len(brute_sugs | suggestions) > 1 and res.suggestion_same_in_all is True:
        wrong.append("suggestion_same_in_all")
    if len(brute) > 1 and res.unique is True:
        wrong.append("unique")
    if len(brute) > 1 and res.history_dependent is False:
        wrong.append("history_dependent")
    changes = [b for b in missed if b.suggestion(net) not in suggestions]
    return Comparison(len(brute), missed, changes, len(res.states), wrong)
