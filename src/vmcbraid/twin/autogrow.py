"""The twin's auto-grow: watching the suggestion over time, and when to braid a module on.

At every check the twin ranks the free leaves where a module may go (the growth policy's
:func:`~vmcbraid.twin.policy.candidates`); the watch keeps the suggestion through near ties
(:func:`~vmcbraid.twin.policy.keep_with_margin`), announces a new one once it has held for
``settle`` seconds, and says when to grow: when the suggestion has held for ``stable_for``
seconds since it last changed or the last growth, and the policy lets auto-grow grow
(:func:`~vmcbraid.twin.policy.may_grow`). Times are passed in; nothing here reads a clock.
"""

from __future__ import annotations

from collections.abc import Sequence

from ..model.advisor import LeafRank
from . import policy
from .scenario import AutoGrow


class AutoGrowWatch:
    """The suggestion over a run's checks (see the module docstring).

    Args:
        autogrow: the scenario's auto-grow settings.
        settle: seconds a new suggestion must hold before it is announced.

    Attributes:
        suggested: the suggestion now (a leaf port), or None.
        since: when it became the suggestion (seconds).
        announced: the last suggestion announced.
    """

    def __init__(self, autogrow: AutoGrow, settle: float) -> None:
        self.autogrow = autogrow
        self.settle = settle
        self.suggested: str | None = None
        self.since = 0.0
        self.announced: str | None = None
        self.last_growth = 0.0

    def check(self, now: float, ranking: Sequence[LeafRank]) -> bool:
        """Take the ranking of a check at ``now``; True when its suggestion is to be announced
        (new, and held for ``settle`` seconds)."""
        top = policy.keep_with_margin(ranking, self.suggested, self.autogrow.margin)
        sug = top.port if top is not None else None
        if sug != self.suggested:
            self.suggested = sug
            self.since = now
        if sug is not None and sug != self.announced and now - self.since >= self.settle:
            self.announced = sug
            return True
        return False

    def due(self, now: float, modules: int) -> str | None:
        """The leaf to braid a module onto now, or None: there is a suggestion, auto-grow may
        grow (:func:`~vmcbraid.twin.policy.may_grow`) and the suggestion has held for
        ``stable_for`` since it changed or since the last growth."""
        ag = self.autogrow
        if self.suggested is None or not policy.may_grow(ag, now, modules):
            return None
        if now - max(self.since, self.last_growth) < ag.stable_for:
            return None
        return self.suggested

    def grew(self, now: float) -> None:
        """A module was braided on at ``now``: the suggestion starts again."""
        self.last_growth = now
        self.suggested = None
