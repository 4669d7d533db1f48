"""The VMC genome (identical on all modules) and the run constants of an experiment."""

from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from typing import Any, ClassVar

from .errors import ConfigError
from .tomldoc import check_format, line_of, parse_toml, require_number

GENOME_FORMAT_VERSION = 1
EXPERIMENT_FORMAT_VERSION = 1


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

    PAPER: ClassVar["Genome"]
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
            _check_parameter(k, getattr(self, k), source, text)

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any], source: str = "genome", text: str | None = None) -> "Genome":
        """Build a genome from a mapping with exactly the eight keys."""
        missing = [k for k in cls.KEYS if k not in data]
        if missing:
            raise ConfigError(
                f"missing key; a genome needs all of {', '.join(cls.KEYS)}",
                source=source,
                key=missing[0],
            )
        values = {k: _check_parameter(k, data[k], source, text) for k in cls.KEYS}
        return cls(**values)

    @classmethod
    def from_toml(cls, text: str, source: str = "genome") -> "Genome":
        """Parse a genome TOML document (see ``examples/genome-paper.toml``)."""
        doc = parse_toml(text, source)
        check_format(doc, "genome", (GENOME_FORMAT_VERSION,), source)
        allowed = set(cls.KEYS) | {"format", "version", "name", "description"}
        unknown = sorted(set(doc) - allowed)
        if unknown:
            raise ConfigError(
                f"unknown key; a genome file has {', '.join(cls.KEYS)} (and optional name, description)",
                source=source,
                key=unknown[0],
                line=line_of(text, unknown[0]),
            )
        return cls.from_mapping(doc, source=source, text=text)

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


_RANGES: dict[str, dict[str, Any]] = {
    "alpha": {"low": 0.0, "high": 1.0, "low_open": True},
    "beta": {"low": 0.0, "low_open": True},
}


def _check_parameter(key: str, value: Any, source: str, text: str | None) -> float:
    return require_number(value, key=key, source=source, line=line_of(text, key), **_RANGES.get(key, {}))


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
    """Constants of one experiment run (not part of the genome).

    Attributes:
        R0: resource generated by a module with no parent connected (0..1).
        sigma: success scale at a growing tip (0..1); ``1/L_max``.
        V0: initial vessel value of every leaf port (>= 0).
        wait_min, wait_max: bounds of the random wait between iterations (seconds).
    """

    R0: float = 1.0
    sigma: float = 1.0
    V0: float = 1.0
    wait_min: float = 0.0
    wait_max: float = 0.0

    def __post_init__(self) -> None:
        require_number(self.R0, key="R0", source="run constants", low=0.0, high=1.0)
        require_number(self.sigma, key="sigma", source="run constants", low=0.0, high=1.0, low_open=True)
        require_number(self.V0, key="V0", source="run constants", low=0.0)
        require_number(self.wait_min, key="wait_min", source="run constants", low=0.0)
        require_number(self.wait_max, key="wait_max", source="run constants", low=self.wait_min)

    @classmethod
    def for_max_leaves(cls, l_max: int, **kwargs: float) -> "RunConstants":
        """Constants with ``sigma = 1/l_max`` so summed success stays in [0, 1]."""
        if isinstance(l_max, bool) or not isinstance(l_max, int) or l_max < 1:
            raise ConfigError(f"expected an integer >= 1, found {l_max!r}", key="l_max")
        return cls(sigma=1.0 / l_max, **kwargs)

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any], source: str = "experiment", text: str | None = None) -> "RunConstants":
        """Read ``R0``, ``l_max`` or ``sigma``, ``V0``, ``wait_min``, ``wait_max`` (all optional)."""
        known = {"R0", "l_max", "sigma", "V0", "wait_min", "wait_max"}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ConfigError(
                f"unknown key; run constants are {', '.join(sorted(known))}",
                source=source,
                key=unknown[0],
                line=line_of(text, unknown[0]),
            )
        if "l_max" in data and "sigma" in data:
            raise ConfigError("give either l_max or sigma, not both", source=source, key="sigma")
        kw: dict[str, float] = {}
        if "l_max" in data:
            lm = data["l_max"]
            if isinstance(lm, bool) or not isinstance(lm, int) or lm < 1:
                raise ConfigError(
                    f"expected an integer >= 1 (the most leaves the structure may grow to), found {lm!r}",
                    source=source,
                    key="l_max",
                    line=line_of(text, "l_max"),
                )
            kw["sigma"] = 1.0 / lm
        if "sigma" in data:
            kw["sigma"] = require_number(
                data["sigma"], key="sigma", source=source, low=0.0, high=1.0, low_open=True, line=line_of(text, "sigma")
            )
        for k, low, high in (("R0", 0.0, 1.0), ("V0", 0.0, None), ("wait_min", 0.0, None), ("wait_max", 0.0, None)):
            if k in data:
                kw[k] = require_number(data[k], key=k, source=source, low=low, high=high, line=line_of(text, k))
        if kw.get("wait_max", 0.0) < kw.get("wait_min", 0.0):
            raise ConfigError(
                "wait_max must be >= wait_min", source=source, key="wait_max", line=line_of(text, "wait_max")
            )
        return cls(**kw)


def parameter_range(key: str) -> tuple[float | None, float | None, bool, bool]:
    """The range a genome parameter is validated against: ``(low, high, low_open,
    high_open)``, None where unbounded (every parameter must also be finite)."""
    if key not in Genome.KEYS:
        raise KeyError(key)
    r = _RANGES.get(key, {})
    return r.get("low"), r.get("high"), bool(r.get("low_open", False)), bool(r.get("high_open", False))
