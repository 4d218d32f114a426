"""The one exception type for mistakes a user can fix (bad file, bad flag, no device).

The CLI prints ``str(error)`` as one line and exits with ``error.exit_code``;
anything else is a bug and shows its traceback.
"""

from __future__ import annotations


class UserError(Exception):
    """A problem with the user's input or environment, explained in one line."""

    exit_code = 2

    def __init__(self, message: str, exit_code: int | None = None) -> None:
        super().__init__(message)
        if exit_code is not None:
            self.exit_code = exit_code


class DataError(UserError):
    """A file or recording that cannot be read or is not what it claims to be (exit 3)."""

    exit_code = 3


class DeviceError(UserError):
    """A device that is absent, busy or answering the wrong thing (exit 4)."""

    exit_code = 4
