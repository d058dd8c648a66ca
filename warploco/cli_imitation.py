"""`warploco` Imitation-stage subcommands (pretrain, ...). Each is a typed function; tyro builds its parser."""

from __future__ import annotations

COMMANDS: dict = {}
"""Subcommand name -> function, merged into ``warploco.cli``."""
