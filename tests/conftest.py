"""Shared test fixtures."""

from __future__ import annotations

from pathlib import Path

import pytest
from _data import require_data


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """The shared data folder (skips, or fails under CI, when it is missing)."""
    return require_data("")
