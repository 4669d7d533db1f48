"""Error types of the model layer.

Every problem with an input file or value is reported as one :class:`ConfigError`
that names where it came from (the file or other source), the key, the line when it
is known, and what was expected.
"""

from __future__ import annotations


class ConfigError(ValueError):
    """A configuration value or file is not what was expected.

    Args:
        message: what is wrong and what was expected.
        source: the file name (or another description of the origin), if known.
        key: the dotted key inside the source, e.g. ``module[2].parent``.
        line: the 1-based line number inside the source, if known.
    """

    def __init__(
        self,
        message: str,
        *,
        source: str | None = None,
        key: str | None = None,
        line: int | None = None,
    ) -> None:
        self.message = message
        self.source = source
        self.key = key
        self.line = line
        super().__init__(str(self))

    def __str__(self) -> str:
        where = ""
        if self.source:
            where = self.source
            if self.line is not None:
                where += f":{self.line}"
            where += ": "
        elif self.line is not None:
            where = f"line {self.line}: "
        if self.key:
            where += f"{self.key}: "
        return where + self.message

    def located(self, source: str | None = None, line: int | None = None) -> ConfigError:
        """Return a copy with ``source`` and ``line`` filled in where still unknown."""
        return type(self)(
            self.message,
            source=self.source or source,
            key=self.key,
            line=self.line if self.line is not None else line,
        )


class StructureError(ConfigError):
    """A structure (modules and their connections) is invalid."""
