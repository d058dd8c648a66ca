"""Rollout export: USD scenes, videos, policies."""
