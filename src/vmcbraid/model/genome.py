"""The VMC genome (identical on all modules) and the run constants of an experiment."""

from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from typing import Any, ClassVar

from .errors import ConfigError
from .reader import Table, document, read_toml, require_number

GENOME_FORMAT_VERSION = 1
EXPERIMENT_FORMAT_VERSION = 1

DEFAULT_L_MAX = 16
"""The default L_max: the most growing tips a structure is assumed to reach (see docs/model.md)."""
DEFAULT_SIGMA = 1.0 / DEFAULT_L_MAX
"""The default success scale σ = 1/L_max, the same for ``node run``, the twin, ``solve`` and the station."""
DEFAULT_WAIT_MIN = 1.0
"""Default shortest random wait between a module's iterations (seconds)."""
DEFAULT_WAIT_MAX = 3.0
"""Default longest random wait between a module's iterations (seconds)."""


@dataclass(frozen=True, slots=True)
class Genome:
    """The eight VMC parameters (docs/model.md). Immutable.

    Attributes:
        omega_c, omega_phi, omega_lambda: production of success at a growing tip
            (constant, tilt and light weights).
        rho_c, rho_phi, rho_lambda: transfer of success through a module
            (constant, tilt and light weights, applied to the module's mean sensors).
        alpha: vessel adaptation rate, in (0, 1].
        beta: competition exponent, > 0.
    """

    omega_c: float
    omega_phi: float
    omega_lambda: float
    rho_c: float
    rho_phi: float
    rho_lambda: float
    alpha: float
    beta: float

    PAPER: ClassVar[Genome]
    KEYS: ClassVar[tuple[str, ...]] = (
        "omega_c",
        "omega_phi",
        "omega_lambda",
        "rho_c",
        "rho_phi",
        "rho_lambda",
        "alpha",
        "beta",
    )

    def __post_init__(self) -> None:
        self.validate()

    def validate(self, source: str = "genome", text: str | None = None) -> None:
        """Raise :class:`ConfigError` naming the key and allowed range if a value is invalid."""
        for k in self.KEYS:
            require_number(getattr(self, k), key=k, source=source, **_RANGES.get(k, {}))

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any], source: str = "genome", text: str | None = None) -> Genome:
        """Build a genome from a mapping with exactly the eight keys (lines found in ``text``)."""
        return cls.from_table(document(data, source, text).root, allow=())

    @classmethod
    def from_table(cls, table: Table, allow: tuple[str, ...] = ("name", "description")) -> Genome:
        """Read the eight parameters from a table of a document (a genome file, a scenario's
        ``[genome]`` table); other keys than those and ``allow`` are rejected."""
        table.only(
            set(cls.KEYS) | set(allow) | ({"format", "version"} if not table.path else set()),
            hint=", ".join(cls.KEYS) + (f" (and optional {', '.join(allow)})" if allow else ""),
        )
        for k in cls.KEYS:
            table.require(k, f"a number; a genome needs all of {', '.join(cls.KEYS)}")
        if "name" in allow:
            table.text("name", None, max_len=200)
        if "description" in allow:
            table.text("description", None)
        return cls(**{k: table.number(k, **_RANGES.get(k, {})) for k in cls.KEYS})

    @classmethod
    def from_toml(cls, text: str, source: str = "genome") -> Genome:
        """Parse a genome TOML document (see ``examples/genome-paper.toml``)."""
        doc = read_toml(text, source, "genome", (GENOME_FORMAT_VERSION,))
        return cls.from_table(doc.root)

    def to_dict(self) -> dict[str, float]:
        """The eight parameters as a plain dict."""
        return asdict(self)

    def to_toml(self, name: str | None = None) -> str:
        """Serialise as a genome TOML document that :meth:`from_toml` reads back exactly."""
        lines = [
            "# vmcbraid genome: identical on all modules; never written by a running node.",
            'format = "vmcbraid.genome"',
            f"version = {GENOME_FORMAT_VERSION}",
        ]
        if name:
            lines.append(f"name = {json.dumps(name)}")
        lines.append("")
        lines.append("# production of success at a growing tip: omega_c + omega_phi*tilt + omega_lambda*light")
        for k in ("omega_c", "omega_phi", "omega_lambda"):
            lines.append(f"{k} = {getattr(self, k)!r}")
        lines.append("# transfer of success through a module: rho_c + rho_phi*tilt_m + rho_lambda*light_m")
        for k in ("rho_c", "rho_phi", "rho_lambda"):
            lines.append(f"{k} = {getattr(self, k)!r}")
        lines.append("# vessel adaptation rate in (0, 1] and competition exponent > 0")
        for k in ("alpha", "beta"):
            lines.append(f"{k} = {getattr(self, k)!r}")
        return "\n".join(lines) + "\n"

    def checksum(self) -> str:
        """A stable 16-hex-digit checksum of the eight values (not of comments or names)."""
        canonical = json.dumps({k: float(getattr(self, k)) for k in self.KEYS}, sort_keys=True)
        return hashlib.sha256(canonical.encode("ascii")).hexdigest()[:16]


WEIGHT_LIMIT = 1e6
"""The largest magnitude of a production or transfer weight (ω, ρ): sums of weights times
sensor values in [0, 1] then never overflow."""
BETA_LIMIT = 1000.0
"""The largest competition exponent β."""
_RANGES: dict[str, dict[str, Any]] = {
    **{
        k: {"low": -WEIGHT_LIMIT, "high": WEIGHT_LIMIT}
        for k in ("omega_c", "omega_phi", "omega_lambda", "rho_c", "rho_phi", "rho_lambda")
    },
    "alpha": {"low": 0.0, "high": 1.0, "low_open": True},
    "beta": {"low": 0.0, "high": BETA_LIMIT, "low_open": True},
}


Genome.PAPER = Genome(
    omega_c=0.0,
    omega_phi=0.5,
    omega_lambda=0.5,
    rho_c=0.9,
    rho_phi=0.1,
    rho_lambda=0.0,
    alpha=0.9,
    beta=2.0,
)

PRESETS: dict[str, Genome] = {"paper": Genome.PAPER}


@dataclass(frozen=True, slots=True)
class RunConstants:
    """Constants of one experiment run (not part of the genome); the default rule is in docs/model.md.

    Attributes:
        R0: resource generated by a module with no parent connected (0..1).
        sigma: success scale at a growing tip, in (0, 1]: ``1/L_max``; by default
            ``1/DEFAULT_L_MAX`` = 1/16, a rule every module can apply without knowing the structure.
        V0: initial vessel value of every leaf port (0..1).
        wait_min, wait_max: bounds of the random wait between iterations (seconds; 0 here,
            1 and 3 when read from a file or the command line, where something waits).
    """

    R0: float = 1.0
    sigma: float = DEFAULT_SIGMA
    V0: float = 1.0
    wait_min: float = 0.0
    wait_max: float = 0.0

    KEYS: ClassVar[tuple[str, ...]] = ("R0", "l_max", "sigma", "V0", "wait_min", "wait_max")

    def __post_init__(self) -> None:
        for k, low, high, low_open in _CONSTANT_RANGES:
            require_number(getattr(self, k), key=k, source="run constants", low=low, high=high, low_open=low_open)
        require_number(self.wait_max, key="wait_max", source="run constants", low=self.wait_min, high=WAIT_LIMIT)

    @property
    def l_max(self) -> float:
        """``1/sigma``: the most growing tips whose summed success stays within [0, 1]."""
        return 1.0 / self.sigma

    @classmethod
    def for_max_leaves(cls, l_max: int, **kwargs: float) -> RunConstants:
        """Constants with ``sigma = 1/l_max`` so summed success stays in [0, 1]."""
        if isinstance(l_max, bool) or not isinstance(l_max, int) or not 1 <= l_max <= L_MAX_LIMIT:
            raise ConfigError(f"expected an integer in [1, {L_MAX_LIMIT}], found {l_max!r}", key="l_max")
        return cls(sigma=1.0 / l_max, **kwargs)

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any], source: str = "experiment", text: str | None = None) -> RunConstants:
        """Read ``R0``, ``l_max`` or ``sigma``, ``V0``, ``wait_min``, ``wait_max`` (all optional)."""
        return cls.from_table(document(data, source, text).root)

    @classmethod
    def from_table(cls, table: Table) -> RunConstants:
        """Read a ``[constants]`` table; what is not given follows the default rule.

        Defaults: R0 = 1, σ = 1/DEFAULT_L_MAX (1/16), V0 = 1, wait 1..3 s (given only
        ``wait_max`` below 1, ``wait_min`` follows it down; given only ``wait_min`` above 3,
        ``wait_max`` follows it up).
        """
        table.only(cls.KEYS)
        if "l_max" in table and "sigma" in table:
            raise table.error("give either l_max or sigma, not both", "sigma")
        kw: dict[str, float] = {}
        if "l_max" in table:
            kw["sigma"] = 1.0 / table.integer("l_max", low=1, high=L_MAX_LIMIT)
        if "sigma" in table:
            kw["sigma"] = table.number("sigma", low=0.0, high=1.0, low_open=True)
        for k, low, high, low_open in _CONSTANT_RANGES:
            if k != "sigma" and k in table:
                kw[k] = table.number(k, low=low, high=high, low_open=low_open)
        if "wait_min" not in kw:
            kw["wait_min"] = min(DEFAULT_WAIT_MIN, kw.get("wait_max", DEFAULT_WAIT_MIN))
        if "wait_max" not in kw:
            kw["wait_max"] = max(DEFAULT_WAIT_MAX, kw["wait_min"])
        if kw["wait_max"] < kw["wait_min"]:
            raise table.error(
                f"wait_max must be >= wait_min (found wait_min {kw['wait_min']:g}, wait_max {kw['wait_max']:g})",
                "wait_max",
            )
        return cls(**kw)


L_MAX_LIMIT = 1_000_000
"""The largest ``l_max`` accepted (σ = 1e-6): beyond it success would drown in any link's noise."""
WAIT_LIMIT = 86_400.0
"""The longest wait between iterations accepted (seconds): one day."""
_CONSTANT_RANGES = (
    ("R0", 0.0, 1.0, False),
    ("sigma", 0.0, 1.0, True),
    ("V0", 0.0, 1.0, False),
    ("wait_min", 0.0, WAIT_LIMIT, False),
    ("wait_max", 0.0, WAIT_LIMIT, False),
)


def leaves_warning(free_leaves: int, sigma: float | None = None) -> str | None:
    """The warning a tool prints when a structure has more growing tips than ``1/sigma``.

    With ``n`` free leaves each producing up to σ, summed success reaches ``n·σ``, which can
    exceed the [0, 1] a wire carries (the transmitters clip it). Returns None when it fits.
    ``sigma=None`` means σ is not known (the station's view of running modules) and the
    default rule is assumed.
    """
    s = DEFAULT_SIGMA if sigma is None else sigma
    if free_leaves * s <= 1.0 + 1e-9:
        return None
    l_max = 1.0 / s
    shown = f"{l_max:.0f}" if abs(l_max - round(l_max)) < 1e-6 else f"{l_max:.3g}"
    which = f"the default sigma = 1/{shown}" if sigma is None else f"sigma = 1/{shown} (l_max {shown})"
    unless = f"unless the modules run with --l-max >= {free_leaves}, " if sigma is None else ""
    fix = "" if sigma is None else f"; set l_max >= {free_leaves} in [constants] (or --l-max)"
    return (
        f"{free_leaves} free leaves, more than 1/sigma with {which}: {unless}summed success can exceed "
        f"the wires' [0, 1]{fix} (see docs/model.md, 'Run constants')"
    )


@dataclass(frozen=True, slots=True)
class Experiment:
    """An experiment file (``format = "vmcbraid.experiment"``): the run constants of a run.

    Attributes:
        name, description: optional text.
        constants: the run constants, the default rule filling what is not given.
        given: the ``[constants]`` keys as written in the file (validated), for merging with
            command-line options.
        source: the file.
    """

    name: str
    description: str
    constants: RunConstants
    given: dict[str, Any]
    source: str = "experiment"

    @classmethod
    def from_toml(cls, text: str, source: str = "experiment") -> Experiment:
        """Parse an experiment file: ``format``, ``version``, optional ``name``, ``description``
        and the ``[constants]`` table."""
        doc = read_toml(text, source, "experiment", (EXPERIMENT_FORMAT_VERSION,))
        root = doc.root
        root.only({"format", "version", "name", "description", "constants"})
        return cls.from_constants_table(
            root.table("constants"), root.text("name", "", max_len=200), root.text("description", "")
        )

    @classmethod
    def from_constants_table(cls, table: Table, name: str = "", description: str = "") -> Experiment:
        """An experiment from the ``[constants]`` table of any file (experiment, structure)."""
        constants = RunConstants.from_table(table)
        return cls(name, description, constants, dict(table.data), table.source)


def parameter_range(key: str) -> tuple[float | None, float | None, bool, bool]:
    """The range a genome parameter is validated against: ``(low, high, low_open,
    high_open)``, None where unbounded (every parameter must also be finite)."""
    if key not in Genome.KEYS:
        raise KeyError(key)
    r = _RANGES.get(key, {})
    return r.get("low"), r.get("high"), bool(r.get("low_open", False)), bool(r.get("high_open", False))
