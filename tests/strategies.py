"""Hypothesis strategies for structures and genomes."""

from __future__ import annotations

from hypothesis import strategies as st

from vmcbraid.model import Genome, Structure

unit = st.floats(min_value=0.0, max_value=1.0, allow_nan=False)


@st.composite
def structures(draw, max_modules: int = 12, multi_parent: bool = False) -> Structure:
    """A random structure grown module by module at random free leaves (earlier modules
    only, so never a cycle); with ``multi_parent``, some modules get 2 or 3 parents."""
    n = draw(st.integers(min_value=1, max_value=max_modules))
    s = Structure()
    for i in range(n):
        s.add_module(
            f"RPN{i + 1}",
            "L0" if i == 0 else "L1",
            light=(draw(unit), draw(unit)),
            tilt=(draw(unit), draw(unit)),
        )
        if i == 0:
            continue
        free = [p for p in s.free_leaves() if p.module != f"RPN{i + 1}"]
        k = draw(st.integers(min_value=1, max_value=min(3, len(free)) if multi_parent else 1))
        picks = draw(st.permutations(free))[:k]
        for p in picks:
            s.attach(f"RPN{i + 1}", p)
    return s


genomes = st.builds(
    Genome,
    omega_c=unit,
    omega_phi=unit,
    omega_lambda=unit,
    rho_c=unit,
    rho_phi=unit,
    rho_lambda=unit,
    alpha=st.floats(min_value=0.05, max_value=1.0),
    beta=st.floats(min_value=0.5, max_value=4.0),
)
