"""Shared fixtures: the paper's transcribed tables (shared/seed/paper_tables.yaml, or docs copy)."""
from __future__ import annotations

from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]


def paper_tables() -> dict:
    """The paper's numbers, from the copy kept in docs/ (transcribed from shared/seed)."""
    return yaml.safe_load((ROOT / "docs" / "paper_tables.yaml").read_text())


@pytest.fixture(scope="session")
def tables() -> dict:
    return paper_tables()
