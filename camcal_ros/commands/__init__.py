"""Subcommands of the ``camcal`` CLI; each module exposes ``register(subparsers)``."""
