"""Where a result came from: the git revision of the source tree the running code was built from (no rclpy).

One implementation for the bags' run info, the sweeps' tables and docs/results.md, which each write it in their
own format.
"""

from __future__ import annotations

import subprocess
from pathlib import Path
from typing import NamedTuple


class SourceRevision(NamedTuple):
    commit: str  # abbreviated hash (12 hex digits, or more where that is ambiguous)
    modified: bool  # tracked files differ from the commit: the results are not that commit's


def source_revision() -> SourceRevision | None:
    """The revision of the checkout that holds this code (the install of ``colcon build`` lies inside it), or
    None outside a git checkout or without git."""
    try:
        described = subprocess.run(["git", "describe", "--always", "--abbrev=12", "--dirty=+"],
                                   cwd=Path(__file__).resolve().parent, capture_output=True, text=True, timeout=5)
    except (OSError, subprocess.SubprocessError):
        return None
    text = described.stdout.strip()
    if described.returncode != 0 or not text:
        return None
    return SourceRevision(text.removesuffix("+"), text.endswith("+"))
