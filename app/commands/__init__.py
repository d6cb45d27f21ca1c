"""Subcommands of ``rehab``: one module each, defining ``add_parser(subparsers)`` (see :mod:`app.cli`)."""
