"""One lookup for the built-in tables of carmnav.xray (materials, detectors): by name, or the object itself."""

from __future__ import annotations

from carmnav.errors import InputError


def lookup(name, table: dict, cls: type, what: str):
    """``name`` itself when it is a ``cls``, else ``table[name]``; an unknown name is an InputError listing the
    known ones (``what``: "material", "detector")."""
    if isinstance(name, cls):
        return name
    found = table.get(str(name))
    if found is None:
        raise InputError(f"unknown {what} {name!r}; use one of {', '.join(table)}")
    return found
