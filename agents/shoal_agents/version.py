"""The version of shoal-agents, and the versions of everything a dataset or a score depends on
(recorded in a dataset's metadata and manifest, a bench result and a training record)."""

from __future__ import annotations

import contextlib
import platform
from importlib import metadata

__version__ = "0.2.0"


#: The distributions a dataset, a training run or a bench score can depend on: the simulator,
#: the environments' APIs, the learners, the statistics and the model formats.
DEPENDENCIES = (
    "shoal", "shoal-agents", "numpy", "scipy", "gymnasium", "pettingzoo", "torch",
    "stable-baselines3", "ray", "minari", "rliable", "arch", "onnx", "onnxruntime",
)  # fmt: skip


def versions() -> dict[str, str]:
    """Python's version and the installed versions of ``DEPENDENCIES`` (those installed)."""
    out = {"python": platform.python_version()}
    for pkg in DEPENDENCIES:
        with contextlib.suppress(metadata.PackageNotFoundError):
            out[pkg] = metadata.version(pkg)
    return out
