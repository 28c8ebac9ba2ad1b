"""Writing output files safely: the output folder is created with a clear error when it cannot be, and each file
is written to a temporary file beside it that then replaces it, so a failure never leaves a half-written file.

This module knows no stage: ``carmnav.io`` (JSON formats) and ``carmnav.ct`` (volumes) both use it, and every
command's ``--out`` goes through it.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from carmnav.errors import InputError

__all__ = ["atomic_write", "ensure_folder"]


def _blocking_file(folder: Path) -> Path | None:
    """The first existing non-folder on the way to ``folder`` (itself included), or None."""
    for p in (folder, *folder.parents):
        if p.exists():
            return None if p.is_dir() else p
    return None


def ensure_folder(folder, what: str = "output folder", create: bool = True) -> Path:
    """Create ``folder`` (and its parents) unless it exists; an :class:`~carmnav.errors.InputError` naming the
    path and the fix when a file stands in the way or the folder cannot be created. ``create=False`` only checks
    that no file stands in the way (a command can call it before its slow part)."""
    folder = Path(folder)
    blocker = _blocking_file(folder)
    if blocker is not None:
        where = "is" if blocker == folder else f"would be inside {blocker}, which is"
        raise InputError(f"{folder}: cannot create the {what}: it {where} an existing file, not a folder; "
                         "choose another path or remove that file")
    if not create:
        return folder
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise InputError(f"{folder}: cannot create the {what} ({e.strerror or e}); choose another path") from None
    return folder


def atomic_write(path, write_fn, suffix: str | None = None) -> Path:
    """Write a file atomically: ``write_fn(tmp_path)`` writes to a temporary file in the same folder, which then
    replaces ``path``. A failure leaves any existing file untouched. The folder is created if needed
    (:func:`ensure_folder`); a ``path`` that is an existing folder is refused with an
    :class:`~carmnav.errors.InputError`."""
    path = Path(path)
    ensure_folder(path.parent)
    if path.is_dir():
        raise InputError(f"{path}: is an existing folder; give a file name to write")
    sfx = suffix if suffix is not None else "".join(path.suffixes) or ".tmp"
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=sfx, dir=path.parent)
    except OSError as e:
        raise InputError(f"{path}: cannot write in {path.parent} ({e.strerror or e}); choose another path") from None
    os.close(fd)
    umask = os.umask(0)
    os.umask(umask)
    try:
        write_fn(Path(tmp))
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp creates 0600; give the file the user's usual permissions
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path
