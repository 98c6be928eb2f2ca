"""Reading the project's JSON and TOML files with one-line errors that name the file and line."""
from __future__ import annotations

import json
import tomllib
from pathlib import Path
from typing import Any


def _text(p: Path, kind: str) -> str:
    """The text of ``p``; ValueError naming the ``kind`` of file when it is missing or unreadable."""
    try:
        return p.read_text()
    except FileNotFoundError:
        raise ValueError(f"{kind} file not found: {p}") from None
    except (OSError, UnicodeDecodeError) as e:
        raise ValueError(f"{kind} file unreadable: {p} ({e})") from None


def read_json(path: "str | Path", kind: str) -> Any:
    """The parsed JSON of ``path``; ValueError naming the ``kind`` of file, the path and the line."""
    p = Path(path)
    try:
        return json.loads(_text(p, kind))
    except json.JSONDecodeError as e:
        raise ValueError(f"{p}: not valid JSON (line {e.lineno}: {e.msg})") from None


def read_toml(path: "str | Path", kind: str) -> dict[str, Any]:
    """The parsed TOML of ``path`` (configs, sweep files); ValueError naming the ``kind`` and the path."""
    p = Path(path)
    try:
        return tomllib.loads(_text(p, kind))
    except tomllib.TOMLDecodeError as e:
        raise ValueError(f"{p}: not valid TOML ({e})") from None
