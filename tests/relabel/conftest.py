"""Fixtures for the relabel tests (helpers in relabel_fixtures.py)."""

from __future__ import annotations

from pathlib import Path

import pytest
from relabel_fixtures import make_tiny_translator, write_recording

FORMATS6 = ("mcap", "ros1", "ros2", "ros2-mcap", "mcap", "ros1")


@pytest.fixture
def six_recordings(tmp_path: Path) -> Path:
    """Six one-episode recordings in all four formats under IN/ (two in a sub-directory)."""
    root = tmp_path / "IN"
    (root / "more").mkdir(parents=True)
    for i, fmt in enumerate(FORMATS6):
        write_recording(root / "more" if i >= 4 else root, f"ep{i}", fmt, seed=i)
    return root


@pytest.fixture(scope="session")
def tiny_translator(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_tiny_translator(tmp_path_factory.mktemp("translator") / "tiny.safetensors")
