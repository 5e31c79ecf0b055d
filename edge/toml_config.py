"""What every TOML configuration of the project shares (the daemon's, training's, a study's): one
error type, and reading a file into a dict with the file named in every error.

It lives in ``edge`` because imports go one way (calib <- edge <- train <- export): the training
side imports it from here, the daemon stays torch-free.
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any


class ConfigError(ValueError):
    """A configuration value is missing, of the wrong type or out of range, or its file is missing
    or not TOML; the message names the file or the key path (``camera.fps: must be > 0, got -2``)."""


def read_toml(path: str | Path, *, what: str = "config file", hint: str = "") -> dict[str, Any]:
    """The TOML document at ``path``; ``ConfigError`` "PATH: no such WHAT[HINT]" or "PATH: not
    valid TOML (...)"."""
    p = Path(path)
    try:
        return tomllib.loads(p.read_text())
    except FileNotFoundError as exc:
        raise ConfigError(f"{p}: no such {what}{hint}") from exc
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{p}: not valid TOML ({exc})") from exc
