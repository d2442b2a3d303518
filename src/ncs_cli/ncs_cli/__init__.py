"""The ``ncs`` command: top-level parser, error handling and exit codes (:mod:`ncs_cli.cli`);
the subcommands come from the ``ncs.commands`` entry points of the installed packages."""
from .cli import GROUP, build_parser, command_entry_points, main

__all__ = ["GROUP", "build_parser", "command_entry_points", "main"]
