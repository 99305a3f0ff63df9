"""Typed errors raised by the library; ``cli.main`` maps them to exit codes.

The core never prints for the user and never exits: it raises one of these, with a
message that says *what* went wrong and *where* (a config key path, a file, a stage).
"""

from __future__ import annotations


class SofttrackError(Exception):
    """Base class of every error softtrack reports to a user (exit code 1)."""

    exit_code = 1


class ConfigError(SofttrackError):
    """A config file is missing, malformed, or has a wrong key, type or value (exit 2)."""

    exit_code = 2


class InputError(SofttrackError):
    """An input file (mesh, matrix, surface) is missing, unreadable or invalid (exit 2)."""

    exit_code = 2


class ParameterError(SofttrackError):
    """A library function got an invalid value for one of its parameters (exit 2).

    Raised by the numerics, which know their own parameters and nothing of the config:
    ``name`` is the parameter exactly as in the function's signature (``"element_size"``,
    ``"rho_inf"``, ``"solver"``, ...) and ``message`` says what is wrong with the value
    (``"must be > 0, got -1"``). A stage maps ``name`` to the config key it came from
    (:func:`softtrack_cli.stages.parameters.parameter_keys`), so that the user reads
    ``[mesh -> surface -> element_size] must be > 0, got -1``; unmapped, the error reads
    ``element_size: must be > 0, got -1``.

    It is not a :class:`ValueError`: a stage's ``except ValueError`` around one call must not
    relabel a parameter error from deeper down (a sparse backend, a solver) with its own key.
    """

    exit_code = 2

    def __init__(self, name: str, message: str) -> None:
        super().__init__(f"{name}: {message}")
        self.name = name
        self.message = message

    @property
    def parameter(self) -> str:
        """The parameter's name (the same as :attr:`name`)."""
        return self.name

    def at(self, key: str) -> "ConfigError":
        """The same error located at a config key path (``mesh -> surface -> element_size``)."""
        return ConfigError(f"[{key}] {self.message}")


class ArtifactError(SofttrackError):
    """An artifact is missing, truncated, of the wrong stage or schema, or stale (exit 2)."""

    exit_code = 2


class DesignImpossibleError(SofttrackError):
    """A design cannot exist: undetectable observer, unstabilisable integral action,
    an infeasible LMI, an unstable reduced model (exit 3)."""

    exit_code = 3


class NumericalError(SofttrackError):
    """A numerical method failed (a solver status that is not a clean optimum, a failed
    re-check, a factorisation that broke down) (exit 3: no design or proof came out)."""

    exit_code = 3


class OutputFolderError(SofttrackError):
    """The artifact folder cannot hold the results: it is a file, lies under a file, is
    read-only or not writable by this user (exit 2: the folder is the user's choice)."""

    exit_code = 2


class StorageError(SofttrackError):
    """Writing a result failed for want of room: the disk or the quota is full, or a file-size
    limit was reached (exit 1: nothing is wrong with the input; the previous file is kept)."""

    exit_code = 1


class ResourceError(SofttrackError):
    """The machine ran out of memory, or a worker process died under a stage (exit 1)."""

    exit_code = 1


class Terminated(BaseException):
    """SIGTERM (or SIGINT sent to the process only), raised in the main thread so that the
    running stage unwinds like on Ctrl-C: temporary files are removed and the previous
    artifacts stay (exit ``128 + signal``: 143 for SIGTERM).

    A ``BaseException``, as ``KeyboardInterrupt`` is: no ``except Exception`` may swallow it.
    """

    def __init__(self, signum: int) -> None:
        super().__init__(signum)
        self.signum = int(signum)

    @property
    def exit_code(self) -> int:
        return 128 + self.signum
