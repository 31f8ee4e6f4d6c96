"""Fixtures for the annotate tests: a headless Debian Chromium driven by selenium."""

from __future__ import annotations

import os
from collections.abc import Iterator

import pytest


@pytest.fixture(scope="module")
def browser(tmp_path_factory: pytest.TempPathFactory) -> Iterator[object]:
    """A headless Chromium. Missing it fails under CI (which installs it), else skips, saying why."""
    from page_actions import find_chromium, start_chromium

    binary, driver_path = find_chromium()
    if binary is None or driver_path is None:
        reason = ("Debian's chromium and chromium-driver are not installed "
                  "(apt-get install -y chromium chromium-driver)")
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail(reason)
        pytest.skip(reason)
    driver = start_chromium(binary, driver_path, tmp_path_factory.mktemp("chromium-profile"))
    try:
        yield driver
    finally:
        driver.quit()
