"""Exception classes shared by every stage.

User errors (bad files, bad parameters) raise a subclass of :class:`InputError`; the CLI turns these into a
one-line message and exit code 2. Anything else is a bug and keeps its traceback.
"""


class CarmnavError(Exception):
    """Base class of every error carmnav raises on purpose."""


class InputError(CarmnavError, ValueError):
    """The user's input (a file, a parameter, a request) is unusable; the message says why and how to fix it."""


class VolumeFileError(InputError):
    """A CT or label volume file is missing, truncated, of an unknown format or not a 3D volume."""


class LabelError(InputError):
    """A label name or id is unknown, or a label table is malformed."""


class GeometryError(InputError):
    """A transform, pose or imager geometry is invalid (NaN, singular, non-rigid, negative size...)."""


class FormatError(InputError):
    """A JSON file does not follow the carmnav formats (docs/conventions.md)."""
