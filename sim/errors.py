"""Exception types shared by every swarmplan package.

Each error carries where it came from; configuration errors name the bad field and the fix.
The CLI turns any :class:`SwarmplanError` into a one-line message and a non-zero exit code.
"""

from __future__ import annotations

__all__ = ["SwarmplanError", "ScenarioError"]


class SwarmplanError(Exception):
    """Base of all errors a user may see (printed without a traceback by the CLI)."""


class ScenarioError(SwarmplanError, ValueError):
    """A scenario file or value is invalid.

    :param problems: one human-readable line per problem, each naming the field
        (``uav.count``) and the allowed range or the fix.
    :param source: the file the scenario came from, if any.
    """

    def __init__(self, problems: list[str], source: str | None = None) -> None:
        self.problems = list(problems)
        self.source = source
        where = f"{source}: " if source else ""
        super().__init__(where + "; ".join(self.problems))
