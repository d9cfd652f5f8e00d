"""Exceptions and warnings raised by cpfw.

Every error about user input names the offending parameter, so a message can be acted on without
reading the source.
"""

from __future__ import annotations


class CpfwError(Exception):
    """Base class of every cpfw exception."""


class ParameterError(CpfwError, ValueError):
    """A parameter has a value outside the accepted ones.

    Attributes
    ----------
    parameter : str
        The name of the parameter, as the user spelled it.
    """

    def __init__(self, parameter: str, message: str):
        self.parameter = parameter
        # one line, whatever the message quotes (an array's repr spans lines)
        message = " ".join(ln.strip() for ln in str(message).splitlines() if ln.strip())
        super().__init__(f"{parameter}: {message}")


class PluginError(CpfwError):
    """Base class of registry errors."""


class UnknownPluginError(PluginError, LookupError):
    """No plugin of that kind is registered under that name."""

    def __str__(self) -> str:  # LookupError would repr() the message
        return str(self.args[0])


class DuplicatePluginError(PluginError):
    """Two providers register a plugin of the same kind under the same name."""


class UnknownNameError(ParameterError, UnknownPluginError):
    """A parameter names a plugin that is not registered (``scheme="eulr"``, ``resampler="x"``).

    Both a :class:`ParameterError` (``parameter`` is the argument) and an
    :class:`UnknownPluginError`; the message lists the registered names.
    """

    def __str__(self) -> str:
        return str(self.args[0])


class PluginLoadWarning(UserWarning):
    """A plugin entry point could not be imported; the rest of the registry still works."""


class StorageError(CpfwError, OSError):
    """A results directory or file cannot be read, written or trusted (disk full, read-only, corrupt).

    The message names the path and says what to do. The command line exits with status 1.
    """


class NumericalError(CpfwError, FloatingPointError):
    """A computation produced non-finite numbers where finite ones are required (a diverged simulation).

    The message names the parameters involved and the time at which the values stopped being finite.
    """


class LockedError(StorageError):
    """Another live process holds the lock of a results directory."""


class StorageWarning(UserWarning):
    """A stored file was not trusted (truncated, corrupt, or of another cell) and is recomputed."""


class MissingDependencyError(CpfwError, ImportError):
    """An optional dependency is not installed; the message names the pip extra that provides it.

    The command line exits with status 1.
    """
