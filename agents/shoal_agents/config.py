"""The hyperparameter TOML files of the trainers (SB3 and RLlib): the packaged ones under
``shoal_agents/configs/``, or a file of your own."""

from __future__ import annotations

import tomllib
from importlib import resources
from pathlib import Path
from typing import Any


def read_config(packaged: str, path: str | Path | None) -> tuple[dict[str, Any], str]:
    """A hyperparameter TOML — ``path``, or the packaged ``configs/<packaged>`` — and how to
    name it in errors. ``ValueError`` (one line) for an unreadable or invalid file. A ``[task]``
    table (a sweep's ``best.toml`` records its task there) is not a hyperparameter: skipped."""
    if path is None:
        text = resources.files("shoal_agents").joinpath(f"configs/{packaged}").read_text()
        where = f"the packaged {packaged}"
    else:
        where = str(path)
        try:
            text = Path(path).read_text()
        except OSError as err:
            raise ValueError(f"cannot read config {path}: {err.strerror or err}") from None
    try:
        cfg = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ValueError(f"config {where} is not valid TOML: {err}") from None
    if isinstance(cfg.get("task"), dict):
        cfg.pop("task")  # a sweep's best.toml: the task it was trained on, for the reader
    return cfg, where
