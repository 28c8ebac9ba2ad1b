"""The ``carmnav`` command line. Each stage adds its commands in a ``_<stage>.py`` module listed in
``_main.COMMAND_MODULES``; user errors end in a one-line message and exit code 2."""

from carmnav.cli._main import app, main

__all__ = ["app", "main"]
