"""The structure graph: RPN modules, their leaf ports and parent ports.

Every module has 2 leaf ports (``RPN1-1``, ``RPN1-2``) and up to 3 parent ports. A
connection plugs a child module's root (one of its parent ports) into a free leaf port of
another module. A leaf port holds at most one child; connections never form a cycle.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from typing import Any

from .errors import ConfigError, StructureError
from .genome import RunConstants
from .ids import MODULE_ID_RULE, is_module_id
from .reader import Document, Table, found, read_toml, require_number, short

LEAVES_PER_MODULE = 2
MAX_PARENTS = 3
STRUCTURE_FORMAT_VERSION = 1
LEVELS = ("L0", "L1", "L2")
MODULE_KEYS = ("id", "level", "light", "tilt", "parent", "name", "note")
"""The keys of a ``[[module]]`` table of a structure file."""
TOP_KEYS = ("format", "version", "name", "description", "constants", "module")
"""The top-level keys of a structure file."""


@dataclass(frozen=True, slots=True, order=True)
class LeafPort:
    """A leaf port of a module: ``leaf`` is 1 or 2; printed as ``RPN1-2``."""

    module: str
    leaf: int

    def __str__(self) -> str:
        return f"{self.module}-{self.leaf}"

    @classmethod
    def parse(cls, text: str) -> LeafPort:
        """Parse ``"RPN1-2"``; raise :class:`StructureError` if malformed."""
        if not isinstance(text, str) or "-" not in text:
            raise StructureError(f"expected a leaf port such as 'RPN1-1' or 'RPN1-2', found {text!r}")
        module, _, leaf = text.rpartition("-")
        if leaf not in ("1", "2") or not is_module_id(module):
            raise StructureError(f"expected a leaf port such as 'RPN1-1' or 'RPN1-2', found {text!r}")
        return cls(module, int(leaf))


@dataclass(slots=True)
class ModuleSpec:
    """One module: id, level, and the sensor values of its two leaves (each 0..1).

    ``light[i]`` is λ and ``tilt[i]`` is φ of leaf ``i+1`` (φ = 1 upright, 0.5 horizontal).
    The reference solver reads them; the runtime reads real or simulated sensors instead.
    """

    id: str
    level: str = "L0"
    light: tuple[float, float] = (0.0, 0.0)
    tilt: tuple[float, float] = (1.0, 1.0)
    parents: list[LeafPort] = field(default_factory=list)  # index = parent port - 1


class Structure:
    """A mutable graph of modules; the order of insertion is kept."""

    def __init__(self) -> None:
        self._modules: dict[str, ModuleSpec] = {}
        self._child_at: dict[LeafPort, str] = {}

    # --- building -----------------------------------------------------------------
    def add_module(
        self,
        module_id: str,
        level: str = "L0",
        light: Iterable[float] = (0.0, 0.0),
        tilt: Iterable[float] = (1.0, 1.0),
    ) -> ModuleSpec:
        """Add a module with no connections. Raise if the id is taken or malformed."""
        if not isinstance(module_id, str) or not is_module_id(module_id):
            raise StructureError(f"module id {short(module_id)} is not valid; expected {MODULE_ID_RULE}, e.g. 'RPN1'")
        if module_id in self._modules:
            raise StructureError(f"module {module_id!r} is defined twice")
        if not isinstance(level, str) or level not in LEVELS:
            raise StructureError(f"level {short(level)} of module {module_id!r} is not one of {', '.join(LEVELS)}")
        spec = ModuleSpec(module_id, level, _pair(light, "light", module_id), _pair(tilt, "tilt", module_id))
        self._modules[module_id] = spec
        return spec

    def attach(self, child: str, port: LeafPort | str) -> int:
        """Plug the root of module ``child`` into leaf ``port``; return the parent port (1..3) used."""
        port = LeafPort.parse(port) if isinstance(port, str) else port
        if child not in self._modules:
            raise StructureError(f"unknown module {child!r}")
        if port.module not in self._modules:
            raise StructureError(f"unknown module {port.module!r} in leaf port '{port}'")
        if port in self._child_at:
            raise StructureError(f"leaf port '{port}' is used twice: it already holds {self._child_at[port]!r}")
        spec = self._modules[child]
        if len(spec.parents) >= MAX_PARENTS:
            raise StructureError(
                f"module {child!r} would get a fourth parent ('{port}'); a module has at most {MAX_PARENTS} parent ports"
            )
        if port.module == child or child in self.ancestors(port.module):
            raise StructureError(
                f"plugging {child!r} into '{port}' makes a cycle: {port.module!r} already grows from {child!r}"
            )
        spec.parents.append(port)
        self._child_at[port] = child
        return len(spec.parents)

    def detach(self, child: str, port: LeafPort | str) -> None:
        """Unplug module ``child`` from leaf ``port``."""
        port = LeafPort.parse(port) if isinstance(port, str) else port
        if self._child_at.get(port) != child:
            raise StructureError(f"module {child!r} is not plugged into '{port}'")
        self._modules[child].parents.remove(port)
        del self._child_at[port]

    def remove_module(self, module_id: str) -> None:
        """Remove a module that has no children, unplugging it from its parents."""
        spec = self.module(module_id)
        kids = [c for p, c in self._child_at.items() if p.module == module_id]
        if kids:
            raise StructureError(f"module {module_id!r} still holds children: {', '.join(sorted(kids))}")
        for p in list(spec.parents):
            self.detach(module_id, p)
        del self._modules[module_id]

    # --- queries --------------------------------------------------------------------
    def __len__(self) -> int:
        return len(self._modules)

    def __iter__(self) -> Iterator[ModuleSpec]:
        return iter(self._modules.values())

    def __contains__(self, module_id: object) -> bool:
        return module_id in self._modules

    def module(self, module_id: str) -> ModuleSpec:
        try:
            return self._modules[module_id]
        except KeyError:
            raise StructureError(f"unknown module {module_id!r}") from None

    @property
    def ids(self) -> list[str]:
        return list(self._modules)

    def child_at(self, port: LeafPort | str) -> str | None:
        port = LeafPort.parse(port) if isinstance(port, str) else port
        return self._child_at.get(port)

    def children(self, module_id: str) -> list[tuple[int, str]]:
        """``(leaf, child id)`` pairs of a module's occupied leaf ports."""
        return [
            (leaf, self._child_at[LeafPort(module_id, leaf)])
            for leaf in range(1, LEAVES_PER_MODULE + 1)
            if LeafPort(module_id, leaf) in self._child_at
        ]

    def parent_port_of(self, child: str, port: LeafPort) -> int:
        """The parent port (1..3) of ``child`` plugged into leaf ``port``."""
        return self.module(child).parents.index(port) + 1

    def ancestors(self, module_id: str) -> set[str]:
        """All modules that ``module_id`` grows from (through any parent port)."""
        seen: set[str] = set()
        stack = [p.module for p in self.module(module_id).parents]
        while stack:
            m = stack.pop()
            if m not in seen:
                seen.add(m)
                stack.extend(p.module for p in self._modules[m].parents)
        return seen

    def roots(self) -> list[str]:
        """Modules with no parent connected (each generates R0)."""
        return [m.id for m in self if not m.parents]

    def free_leaves(self) -> list[LeafPort]:
        """Leaf ports with no child: the growing tips."""
        return [
            LeafPort(m.id, leaf)
            for m in self
            for leaf in range(1, LEAVES_PER_MODULE + 1)
            if LeafPort(m.id, leaf) not in self._child_at
        ]

    def free_leaf_count(self) -> int:
        """How many leaf ports have no child (``len(free_leaves())`` in O(1))."""
        return LEAVES_PER_MODULE * len(self._modules) - len(self._child_at)

    def topological_order(self) -> list[str]:
        """Module ids with every parent before its children (Kahn's algorithm)."""
        indeg = {m.id: len(m.parents) for m in self}
        order = [m for m, d in indeg.items() if d == 0]
        i = 0
        while i < len(order):
            for _, c in self.children(order[i]):
                indeg[c] -= 1
                if indeg[c] == 0:
                    order.append(c)
            i += 1
        return order

    def copy(self) -> Structure:
        new = Structure()
        for m in self:
            new.add_module(m.id, m.level, m.light, m.tilt)
        for m in self:
            for p in m.parents:
                new._attach_unchecked(m.id, p)  # a copy of a valid structure is valid
        return new

    def _attach_unchecked(self, child: str, port: LeafPort) -> None:
        """Plug without the cycle check (callers check the whole structure once)."""
        self._modules[child].parents.append(port)
        self._child_at[port] = child

    def has_cycle(self) -> bool:
        """True when some module grows (through its parents) from itself."""
        return _has_cycle(list(self._modules), [(child, port.module) for port, child in self._child_at.items()])

    # --- files -------------------------------------------------------------------------
    @classmethod
    def from_toml(cls, text: str, source: str = "structure") -> Structure:
        """Parse a structure TOML document (format ``vmcbraid.structure``, version 1).

        Each ``[[module]]`` table has ``id``, optional ``level`` (L0, L1, L2), optional
        ``light`` and ``tilt`` (two numbers in [0, 1], leaf 1 then leaf 2) and optional
        ``parent``: a list of up to 3 leaf ports that the module's root is plugged into.
        The optional ``[constants]`` table is checked by :meth:`RunConstants.from_table`
        (see :func:`vmcbraid.files.load_structure`); any other key is an error.
        """
        return parse_structure(text, source)[0]

    @classmethod
    def from_document(cls, doc: Mapping[str, Any] | Document, source: str, text: str | None = None) -> Structure:
        """Build from an already parsed document that has a ``module`` array of tables."""
        d = doc if isinstance(doc, Document) else Document(doc, source, text)
        return cls.from_tables(d.root, MODULE_KEYS)

    @classmethod
    def from_tables(cls, root: Table, module_keys: tuple[str, ...] = MODULE_KEYS) -> Structure:
        """Build from the ``[[module]]`` tables of ``root`` (a structure or connectivity file).

        Linear in the number of modules: lines are looked up only for an error, and cycles are
        checked once for the whole structure.
        """
        tables = root.tables("module", low=1, what="each with an id")
        st = cls()
        allowed = frozenset(module_keys)
        for t in tables:
            t.only(allowed, hint=", ".join(module_keys))
            if "id" not in t:
                raise StructureError(
                    "missing key 'id' (e.g. id = \"RPN1\")", source=t.source, key=t.key("id"), line=t.line()
                )
            mid = t.get("id")
            for key in ("light", "tilt"):
                if key in t:
                    try:
                        _pair(t.get(key), key, mid if is_module_id(mid) else "?")
                    except ConfigError as exc:  # the line is looked up only now
                        raise StructureError(exc.message, source=t.source, key=t.key(key), line=t.line(key)) from None
            if "name" in t:
                t.text("name", max_len=200)
            if "note" in t:
                t.text("note")
            level = t.get("level", "L0")
            try:
                st.add_module(mid, level, t.get("light", (0.0, 0.0)), t.get("tilt", (1.0, 1.0)))
            except ConfigError as exc:
                k = "level" if exc.message.startswith("level ") else "id"
                raise StructureError(exc.message, source=t.source, key=t.key(k), line=t.line(k)) from None
        plugs: list[tuple[Table, str, LeafPort]] = []
        for t in tables:
            mid = t.get("id")
            if "parent" not in t:
                continue
            ports = t.strings("parent", single=True, what='leaf ports such as "RPN1-1"', max_items=MAX_PARENTS + 1)
            for p in ports:
                try:
                    port = LeafPort.parse(p)
                    st._check_plug(mid, port)
                except ConfigError as exc:
                    raise StructureError(
                        f"{mid}: {exc.message}", source=t.source, key=t.key("parent"), line=t.line("parent")
                    ) from None
                st._attach_unchecked(mid, port)
                plugs.append((t, mid, port))
        if st.has_cycle():
            # the plug (in file order) that closes the first cycle, as attach() one by one would
            # find it: the shortest prefix of the plugs that has a cycle (binary search, O(n log n))
            lo, hi = 1, len(plugs)
            while lo < hi:
                mid = (lo + hi) // 2
                if _has_cycle(st.ids, [(c, p.module) for _, c, p in plugs[:mid]]):
                    hi = mid
                else:
                    lo = mid + 1
            t, mid_id, port = plugs[lo - 1]
            raise StructureError(
                f"{mid_id}: plugging {mid_id!r} into '{port}' makes a cycle: {port.module!r} already grows from {mid_id!r}",
                source=t.source,
                key=t.key("parent"),
                line=t.line("parent"),
            )
        return st

    def _check_plug(self, child: str, port: LeafPort) -> None:
        """What :meth:`attach` checks, except the cycle (O(1))."""
        if port.module not in self._modules:
            raise StructureError(f"unknown module {port.module!r} in leaf port '{port}'")
        if port in self._child_at:
            raise StructureError(f"leaf port '{port}' is used twice: it already holds {self._child_at[port]!r}")
        if len(self._modules[child].parents) >= MAX_PARENTS:
            raise StructureError(
                f"module {child!r} would get a fourth parent ('{port}'); a module has at most {MAX_PARENTS} parent ports"
            )
        if port.module == child:
            raise StructureError(f"plugging {child!r} into '{port}' makes a cycle: a module cannot hold itself")

    def to_toml(self, l_max: int | None = None, constants: Any = None) -> str:
        """Serialise as a structure TOML document that :meth:`from_toml` reads back.

        ``l_max`` (or ``constants``, a :class:`~vmcbraid.model.RunConstants`) is written in
        the ``[constants]`` table, where :func:`vmcbraid.files.load_structure` reads it.
        """
        out = ['format = "vmcbraid.structure"', f"version = {STRUCTURE_FORMAT_VERSION}"]
        if l_max is not None or constants is not None:
            out += ["", "[constants]"]
            if constants is not None:
                out.append(f"R0 = {float(constants.R0)!r}")
            if l_max is not None:
                out.append(f"l_max = {int(l_max)}")
            elif constants is not None:
                out.append(f"sigma = {float(constants.sigma)!r}")
            if constants is not None:
                out += [
                    f"V0 = {float(constants.V0)!r}",
                    f"wait_min = {float(constants.wait_min)!r}",
                    f"wait_max = {float(constants.wait_max)!r}",
                ]
        for m in self:
            out += ["", "[[module]]", f'id = "{m.id}"', f'level = "{m.level}"']
            out.append(f"light = [{m.light[0]!r}, {m.light[1]!r}]")
            out.append(f"tilt = [{m.tilt[0]!r}, {m.tilt[1]!r}]")
            if m.parents:
                out.append("parent = [" + ", ".join(f'"{p}"' for p in m.parents) + "]")
        return "\n".join(out) + "\n"


def _pair(
    values: Any,
    what: str,
    module_id: str,
    source: str | None = None,
    key: str | None = None,
    line: int | None = None,
) -> tuple[float, float]:
    if type(values) in (list, tuple) and len(values) == LEAVES_PER_MODULE:
        a, b = values
        if type(a) in (float, int) and type(b) in (float, int) and 0.0 <= a <= 1.0 and 0.0 <= b <= 1.0:
            return (float(a), float(b))  # the common case, without building error texts
    expected = f"{what} of module {module_id!r}: expected two numbers in [0, 1] (leaf 1, leaf 2)"
    if isinstance(values, (str, bytes, dict)) or not isinstance(values, Iterable):
        raise StructureError(f"{expected}, found {found(values)}", source=source, key=key, line=line)
    vals = list(values)
    if len(vals) != LEAVES_PER_MODULE:
        raise StructureError(f"{expected}, found {found(vals)}", source=source, key=key, line=line)
    out = []
    for v in vals:
        try:
            out.append(require_number(v, key=key or what, source=source or "structure", low=0.0, high=1.0, line=line))
        except ConfigError as exc:
            raise StructureError(exc.message, source=source, key=key or what, line=line) from None
    return (out[0], out[1])


def _has_cycle(ids: list[str], edges: list[tuple[str, str]]) -> bool:
    """True when the graph of (child, parent module) edges has a cycle (Kahn's algorithm)."""
    indeg = dict.fromkeys(ids, 0)
    kids: dict[str, list[str]] = {}
    for child, parent in edges:
        indeg[child] += 1
        kids.setdefault(parent, []).append(child)
    todo = [m for m, d in indeg.items() if d == 0]
    seen = 0
    while todo:
        m = todo.pop()
        seen += 1
        for c in kids.get(m, ()):
            indeg[c] -= 1
            if indeg[c] == 0:
                todo.append(c)
    return seen != len(indeg)


def parse_structure(text: str, source: str = "structure") -> tuple[Structure, RunConstants]:
    """Parse a structure file and its optional ``[constants]`` table (one parse of the text).

    Returns:
        The structure and its :class:`~vmcbraid.model.RunConstants`: what the table gives,
        the default rule (docs/model.md) for the rest.
    """
    doc = read_toml(text, source, "structure", (STRUCTURE_FORMAT_VERSION,))
    root = doc.root
    root.only(TOP_KEYS)
    root.text("name", None, max_len=200)
    root.text("description", None)
    constants = RunConstants.from_table(root.table("constants"))
    return Structure.from_tables(root, MODULE_KEYS), constants
