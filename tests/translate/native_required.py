"""The native kernels for the tests that exercise them: there, or a test failure that says why.

A skip would let a change that breaks the C source pass CI while users silently get the slower
path, so a skip is allowed only where no C compiler exists at all (or the kernels are switched
off) and not under CI (``$CI`` set): there a missing compiler fails too.
"""

from __future__ import annotations

import os

import pytest

from sketchify.translate.backends import native


def require_native(m: int = 8) -> native.Kernels:
    """The kernels for F(m x m, 3 x 3), else skip (no compiler, not CI) or fail naming why."""
    k = native.kernels(m)
    if k is not None:
        return k
    reason = native.unavailable(m)
    present = native.compiler() is not None and native.enabled()
    if not present and not os.environ.get("CI"):
        pytest.skip(f"native kernels: {reason}")
    pytest.fail(f"native kernels did not build: {reason}", pytrace=False)


@pytest.fixture
def kernels8() -> native.Kernels:
    return require_native(8)
