"""The one progress bar every command shows on stderr (tqdm), so they all look and behave alike.

On a terminal it redraws as usual; when stderr is a file or a pipe (CI logs, ``2> run.log``) it
redraws at most every 30 s, so a long job leaves a readable log instead of a line per step.
"""

from __future__ import annotations

import sys
from collections.abc import Iterable
from typing import Any

LOG_INTERVAL_S = 30.0


def bar(total: int | None = None, desc: str = "", unit: str = "it", *, enabled: bool = True,
        initial: int = 0, iterable: Iterable | None = None, leave: bool = True) -> Any:
    """A tqdm bar on stderr (``enabled`` False: one that shows nothing but still counts)."""
    from tqdm import tqdm

    interactive = hasattr(sys.stderr, "isatty") and sys.stderr.isatty()
    return tqdm(iterable, total=total, desc=desc, unit=unit, initial=initial, file=sys.stderr,
                dynamic_ncols=True, disable=not enabled, leave=leave,
                mininterval=0.1 if interactive else LOG_INTERVAL_S)
