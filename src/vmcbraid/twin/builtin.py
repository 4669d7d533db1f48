"""The scenarios and genomes shipped inside the package, found by name.

Every ``vmcbraid/data/scenarios/NAME.toml`` is a built-in scenario called ``NAME`` (the
folder is read as it is, so a scenario added there is listed and runnable without any other
change); ``examples/scenarios`` in the repository is a link to that folder, so there is one
copy. ``vmcbraid/data/genome-NAME.toml`` are the built-in genomes (``paper``).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from importlib import resources
from importlib.abc import Traversable

from ..files import builtin_choice, builtin_names, package_folder
from ..model import ConfigError
from .scenario import Scenario, load_scenario

SCENARIO_FOLDER = ("data", "scenarios")
"""Where the built-in scenarios are, inside the ``vmcbraid`` package."""


def _scenario_folder() -> Traversable:
    return package_folder(*SCENARIO_FOLDER)


def builtin_scenario_names() -> list[str]:
    """Names of the built-in scenarios, sorted (``characterisation``, ...)."""
    return builtin_names(_scenario_folder())


def builtin_scenario_text(name: str) -> str:
    """The text of the built-in scenario ``name``; :class:`ConfigError` for an unknown name."""
    return _builtin_file(name).read_text(encoding="utf-8")


def _builtin_file(name: str) -> Traversable:
    names = builtin_scenario_names()
    if name not in names:
        raise ConfigError(
            f"no built-in scenario {name!r}; the built-in scenarios are {', '.join(names) or 'none'} (vmcbraid twin list)",
            key="scenario",
        )
    return _scenario_folder().joinpath(f"{name}.toml")


def load_builtin_scenario(name: str) -> Scenario:
    """Load and check the built-in scenario ``name``."""
    with resources.as_file(_builtin_file(name)) as path:
        return load_scenario(path)


def resolve_scenario(arg: str | os.PathLike[str]) -> Scenario:
    """A scenario file's path, or the name of a built-in scenario, loaded and checked.

    An existing file always wins; otherwise a plain name (no folder, no ``.toml``) is looked
    up among the built-in scenarios. Anything else is a :class:`ConfigError` that names both
    possibilities.
    """
    path, name, names = builtin_choice(arg, _scenario_folder())
    if path is not None:
        return load_scenario(path)
    if name is not None:
        return load_builtin_scenario(name)
    raise ConfigError(
        f"file not found; expected a scenario file or the name of a built-in scenario ({', '.join(names) or 'none'}; see 'vmcbraid twin list')",
        source=os.fspath(arg),
    )


def scenario_needs(sc: Scenario) -> tuple[str, ...]:
    """The optional Python packages running ``sc`` needs (import names): the sun's
    (astral, the ``twin`` extra) when its environment has one; none otherwise."""
    from .sun import NEEDS

    return NEEDS if sc.environment.sun is not None else ()


def require_scenario_extras(sc: Scenario) -> None:
    """:class:`ConfigError` naming the package and the extra when what ``sc`` needs is not
    installed (called before a run creates anything)."""
    from ..extras import require

    require(scenario_needs(sc), f"the scenario {sc.name!r} (its [environment.sun])", prefer="twin")


@dataclass(frozen=True, slots=True)
class BuiltinGenome:
    """A genome file shipped in the package (``vmcbraid/data/genome-NAME.toml``)."""

    name: str
    resource: str


def builtin_genomes() -> list[BuiltinGenome]:
    """The built-in genome files, sorted by name."""
    data = resources.files("vmcbraid").joinpath("data")
    out = []
    for p in data.iterdir():
        if p.name.startswith("genome-") and p.name.endswith(".toml") and p.is_file():
            out.append(BuiltinGenome(p.name[len("genome-") : -len(".toml")], f"vmcbraid/data/{p.name}"))
    return sorted(out, key=lambda g: g.name)
