"""The evolution configs shipped inside the package, found by name.

Every ``vmcbraid/data/evolve/NAME.toml`` is a built-in config called ``NAME`` (``reach``);
``examples/evolve`` in the repository is a link to that folder, so there is one copy. The
scenario a built-in config grows in is a built-in scenario too (``environment = "shelf"``),
so it resolves inside an installed package as in the checkout.
"""

from __future__ import annotations

import os
from importlib.abc import Traversable
from pathlib import Path

from ..files import builtin_choice, builtin_names, package_folder
from ..model import ConfigError

CONFIG_FOLDER = ("data", "evolve")
"""Where the built-in evolution configs are, inside the ``vmcbraid`` package."""


def config_folder() -> Traversable:
    return package_folder(*CONFIG_FOLDER)


def builtin_config_names() -> list[str]:
    """Names of the built-in evolution configs, sorted."""
    return builtin_names(config_folder())


def resolve_config(arg: str | os.PathLike[str], key: str = "config") -> Path:
    """A config file's path, or the path of the built-in config ``arg``.

    An existing file always wins; otherwise a plain name (no folder, no ``.toml``) is looked
    up among the built-in configs. Anything else is a :class:`ConfigError` naming both."""
    path, name, names = builtin_choice(arg, config_folder())
    if path is not None:
        return path
    if name is not None:
        return Path(str(config_folder().joinpath(f"{name}.toml")))
    raise ConfigError(
        f"file not found; expected an evolution config file or the name of a built-in one "
        f"({', '.join(names) or 'none'}; see 'vmcbraid evolve list')",
        source=os.fspath(arg),
    )
