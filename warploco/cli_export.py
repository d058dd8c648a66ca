"""`warploco` Export subcommands (export-usd, video, export-policy, ...). Each is a typed function; tyro builds its parser."""

from __future__ import annotations

COMMANDS: dict = {}
"""Subcommand name -> function, merged into ``warploco.cli``."""
