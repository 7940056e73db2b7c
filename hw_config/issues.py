"""Validation findings: one :class:`ConfigIssue` per problem, all of a file in one :class:`ConfigError`.

A user fixing a config file wants every mistake at once, each pointing at the
file and the key, so the loader never stops at the first problem.
:class:`ConfigError` is a :class:`pmpc.errors.UserError`, so any command that
loads a config prints the issues one per line and exits with code 2 without
catching anything itself.
"""

from __future__ import annotations

from dataclasses import dataclass

from pmpc.errors import UserError

__all__ = ["ConfigIssue", "ConfigError"]


@dataclass(frozen=True)
class ConfigIssue:
    """One problem: which file, where in it (``controller.d_safe_m``, ``robots[2]``), and why."""

    file: str
    key_path: str
    reason: str

    def __str__(self) -> str:
        # A problem with the file as a whole (missing, unreadable) has no key to name:
        # "x.yaml: no such file", the form every command uses for a missing file.
        if self.key_path == "(file)":
            return f"{self.file}: {self.reason}"
        return f"{self.file}: {self.key_path}: {self.reason}"


class ConfigError(UserError):
    """A configuration file did not validate; ``issues`` lists every problem found."""

    def __init__(self, issues: list[ConfigIssue]) -> None:
        self.issues = list(issues)
        lines = [str(i) for i in self.issues] or ["invalid configuration"]
        super().__init__(lines[0] if len(lines) == 1 else f"{len(lines)} configuration issues", lines=lines)
