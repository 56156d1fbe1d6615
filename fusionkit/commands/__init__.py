"""Subcommands of the ``fusionkit`` CLI, one module per area."""
