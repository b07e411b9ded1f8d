"""Subcommands of ``ibg``."""
