"""The version of shoal-agents, and the versions of what made a dataset (recorded in its
metadata and manifest)."""

from __future__ import annotations

import contextlib
import platform
from importlib import metadata

__version__ = "0.2.0"


def versions() -> dict[str, str]:
    """Python's version and the installed versions of shoal, shoal-agents, numpy, gymnasium and
    minari (those installed)."""
    out = {"python": platform.python_version()}
    for pkg in ("shoal", "shoal-agents", "numpy", "gymnasium", "minari"):
        with contextlib.suppress(metadata.PackageNotFoundError):
            out[pkg] = metadata.version(pkg)
    return out
