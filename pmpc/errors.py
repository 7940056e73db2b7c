"""The one exception type for mistakes a user can fix.

Commands raise :class:`UserError` for bad input (a wrong flag value, a file
that cannot be written, a configuration that does not validate). The CLI
prints it as one line and exits with code 2, never with a traceback;
anything else that escapes is a bug and keeps its traceback.
"""

from __future__ import annotations


class UserError(Exception):
    """A mistake in the user's input, reported as one line, exit code 2.

    ``lines`` may carry several messages (for example every validation error
    of a configuration file); they are printed one per line.
    """

    def __init__(self, message: str, lines: list[str] | None = None, code: int = 2) -> None:
        super().__init__(message)
        self.lines = list(lines) if lines else [message]
        self.code = code
