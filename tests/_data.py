"""Where the shared, read-only motion data lives, and how a test asks for it.

Import as ``from _data import require_data`` (pytest puts ``tests/`` on ``sys.path``).
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

#: ``../shared/data`` relative to the repository root.
SHARED_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"


def require_data(relpath: str = "") -> Path:
    """Path of ``relpath`` under the shared data folder, or end the test if it is missing.

    Missing data fails the test loudly when the ``CI`` environment variable is set (CI must have
    the data) and skips it with the reason otherwise (a developer checkout without the data).
    """
    path = SHARED_DATA / relpath
    if not path.exists():
        msg = f"shared data not found: {path} (expected ../shared/data beside the repository)"
        if os.environ.get("CI"):
            pytest.fail(f"{msg}; CI is set, so the data must be present", pytrace=False)
        pytest.skip(msg)
    return path
