"""Reading the project's JSON files with one-line errors that name the file and line."""
from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any


def read_json(path: "str | Path", kind: str) -> Any:
    """The parsed JSON of ``path``; ValueError naming the ``kind`` of file, the path and the line."""
    p = Path(path)
    try:
        return json.loads(p.read_text())
    except FileNotFoundError:
        raise ValueError(f"{kind} file not found: {p}") from None
    except (OSError, UnicodeDecodeError) as e:
        raise ValueError(f"{kind} file unreadable: {p} ({e})") from None
    except json.JSONDecodeError as e:
        raise ValueError(f"{p}: not valid JSON (line {e.lineno}: {e.msg})") from None


def check_writable(path: "str | Path", what: str, force: bool = True) -> Path:
    """``path`` if a file can be written there; ValueError naming ``what`` otherwise.

    Checked before the long work that produces the file: the parent directory exists and is
    writable, ``path`` is not a directory, and (unless ``force``) no file is there already.
    """
    p = Path(path)
    parent = p.parent if str(p.parent) else Path(".")
    if p.is_dir():
        raise ValueError(f"{what} {p} is a directory")
    if not parent.is_dir():
        raise ValueError(f"{what} {p}: no such directory {parent}")
    if not os.access(parent, os.W_OK):
        raise ValueError(f"{what} {p}: directory {parent} is not writable")
    if p.exists() and not force:
        raise ValueError(f"{what} {p} exists; choose another path or pass --force to overwrite it")
    return p
