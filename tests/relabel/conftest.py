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
def long_ros2_bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 20000-frame ROS 2 bag directory, ``a-long`` (written once, ~3 s): a worker reads it for
    about a second, long enough for the kill tests to land inside a run even on a loaded
    machine (3000 frames took ~0.2 s, and the kill sometimes came after the run)."""
    root = tmp_path_factory.mktemp("long")
    write_recording(root, "a-long", "ros2", seed=1, n=20000)
    return root / "a-long"


@pytest.fixture(scope="session")
def tiny_translator(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_tiny_translator(tmp_path_factory.mktemp("translator") / "tiny.safetensors")
