"""The exception family of morph.

Every error a user can cause (a bad mesh, a bad scene or settings file, a bad argument) is a
:class:`MorphInputError`; the command line prints its one-line message and exits with status 2.
Problems of the machine rather than the input (no usable ray-tracing backend) are
:class:`MorphBackendError`, exit status 3.
"""


class MorphError(Exception):
    """Base class of all errors raised on purpose by morph."""

    exit_code = 1


class MorphInputError(MorphError, ValueError):
    """Bad user input. The message names the file, key or argument and what was wrong."""

    exit_code = 2


class MorphBackendError(MorphError, RuntimeError):
    """No usable Mitsuba / Dr.Jit backend on this machine (for example no LLVM 17+)."""

    exit_code = 3
