"""Subcommands of the ``mission`` CLI, one module each (see :mod:`mission.cli`)."""
