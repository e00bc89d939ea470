"""The package's one exception hierarchy.

The command-line tools turn every :class:`ObikError` into one line on stderr and exit code 1;
anything else is a bug and shows its traceback.
"""

from __future__ import annotations


class ObikError(Exception):
    """Base of every error the package raises on purpose."""


class InputError(ObikError):
    """Input that cannot be used: a missing or malformed file, a wrong shape, a bad option."""


class SchemaError(InputError):
    """A file of another format or schema version than the one expected."""


class ShapeError(InputError):
    """An array whose shape or dtype is not the one documented."""


class SceneError(InputError):
    """A mechanism (MJCF) that cannot be loaded or lacks what a command needs."""


class StageError(ObikError):
    """A stage of a pipeline run (obik-run) failed; the message names the stage."""


class OutputExistsError(ObikError):
    """The output already exists and ``--overwrite`` was not given."""


class Terminated(BaseException):
    """The process was asked to stop (SIGTERM, SIGHUP): unwinds like Ctrl-C (not an error to
    catch with the others), removing staged output; a servo loop zeroes its commands first."""
