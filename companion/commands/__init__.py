"""Subcommands of the ``companion`` CLI (see companion.cli)."""
