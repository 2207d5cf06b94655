"""The project's own error types. The CLI turns every :class:`UserError` into one line
``partaware: error: ...`` and exit status 2; any other exception is a bug and keeps its traceback."""

from __future__ import annotations


class UserError(Exception):
    """Bad input or a state the user can fix (a flag, a path, a file): reported in one line."""


class ConfigError(UserError, ValueError):
    """A configuration value that cannot work; the message says how to fix it."""


class UsageError(UserError):
    """A command-line usage error (unknown flag, missing argument)."""


class CheckpointError(UserError, RuntimeError):
    """No usable checkpoint, or one that does not belong to this run."""


class UntrustedCheckpointError(CheckpointError):
    """A file holding objects other than tensors and plain values: refused, never loaded."""


class NonFiniteError(FloatingPointError):
    """A loss, gradient, bonus or policy output became NaN/inf; the run stops and keeps its last good
    checkpoint (a debug checkpoint is written under its own name)."""
