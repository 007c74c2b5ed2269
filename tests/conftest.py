"""Shared test fixtures and paths."""

from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
