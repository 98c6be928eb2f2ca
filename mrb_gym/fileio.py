"""Reading the project's JSON files with one-line errors that name the file and line."""
from __future__ import annotations

import json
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

