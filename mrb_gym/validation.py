"""Input checks shared by the CLIs and the library: one-line errors before the long work.

Every function raises ``ValueError`` with one line that names the input (a flag, a config
key, a scenario field) and the allowed range; the CLIs print it as ``<tool>: error: ...``
and exit with status 2 (``OneLineParser`` does the same for argparse's own errors).
"""
from __future__ import annotations

import argparse
import difflib
import math
import shutil
import sys
import tempfile
from collections.abc import Iterable
from pathlib import Path
from typing import Any, NoReturn


class OneLineParser(argparse.ArgumentParser):
    """``argparse.ArgumentParser`` whose usage errors are one line on stderr and exit 2
    (argparse's default prints the usage block first)."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message.splitlines()[0] if message else 'bad arguments'}\n")


def fail(prog: str, err: BaseException | str) -> NoReturn:
    """Print ``<prog>: error: <first line>`` on stderr and exit with status 2."""
    text = str(err).strip().splitlines()
    print(f"{prog}: error: {text[0] if text else type(err).__name__}", file=sys.stderr)
    raise SystemExit(2)


def nearest(name: str, valid: Iterable[str]) -> str:
    """``"; did you mean 'x'?"`` for the closest valid name (difflib), or ``""``."""
    close = difflib.get_close_matches(name, list(valid), n=1, cutoff=0.6)
    return f"; did you mean {close[0]!r}?" if close else ""


def check_keys(where: str, given: Iterable[str], valid: Iterable[str]) -> None:
    """Every key of ``given`` is in ``valid``; else a ValueError naming the first unknown one
    and the nearest valid one."""
    valid = sorted(valid)
    for k in given:
        if k not in valid:
            raise ValueError(f"{where}: unknown key {k!r}{nearest(k, valid)} (valid: {', '.join(valid)})")


def check_int(name: str, value: Any, lo: int | None = None, hi: int | None = None) -> int:
    """``value`` as an int within [lo, hi] (either end open if None); bools are not ints."""
    rng = _range_text(lo, hi)
    if isinstance(value, bool) or not isinstance(value, int):
        raise ValueError(f"{name} must be an integer{rng}, got {value!r}")
    v = int(value)
    if (lo is not None and v < lo) or (hi is not None and v > hi):
        raise ValueError(f"{name} must be an integer{rng}, got {v}")
    return v


def check_number(name: str, value: Any, lo: float | None = None, hi: float | None = None,
                 lo_open: bool = False, unit: str = "") -> float:
    """``value`` as a finite float within [lo, hi] (``lo_open``: lo excluded)."""
    u = f" {unit}" if unit else ""
    rng = _range_text(lo, hi, lo_open, u)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ValueError(f"{name} must be a finite number{rng}, got {value!r}")
    v = float(value)
    if (lo is not None and (v < lo or (lo_open and v == lo))) or (hi is not None and v > hi):
        raise ValueError(f"{name} must be a number{rng}, got {v:g}{u}")
    return v


#: s, the longest control period the envs take (below 10 Hz the rig's dead time and the road's slip
#: cycles fall inside one period)
MAX_PERIOD = 0.1


def check_period(dt: Any) -> float:
    """``dt`` as an env's control period in (0, ``MAX_PERIOD``] s, else a ValueError naming it."""
    if isinstance(dt, bool) or not (isinstance(dt, (int, float)) and 0 < dt <= MAX_PERIOD):
        raise ValueError(f"dt must be a control period in (0, {MAX_PERIOD:g}] s, got {dt!r}")
    return float(dt)


def check_like(name: str, value: Any, like: Any) -> None:
    """``value`` has the type of ``like`` (a shipped config's value; an int is a valid float), else a
    ValueError naming ``name`` and the type wanted."""
    kinds = {bool: "true or false", int: "an integer", float: "a number", str: "a string", list: "a list",
             dict: "a table"}
    want = type(like)
    ok = (isinstance(value, bool) if want is bool else
          isinstance(value, (int, float)) and not isinstance(value, bool) if want is float else
          isinstance(value, int) and not isinstance(value, bool) if want is int else isinstance(value, want))
    if not ok:
        raise ValueError(f"{name} must be {kinds.get(want, want.__name__)}, got {value!r}")


def check_switch_or_fields(name: str, value: Any, cls: type, source: str) -> None:
    """``value`` is true, false or a table of the dataclass ``cls``'s fields (``env.randomize``):
    unknown keys named as ``check_keys`` does, the values checked by ``cls`` itself; else a ValueError."""
    from dataclasses import fields

    if isinstance(value, dict):
        check_keys(f"{source} [{name}]", value, {f.name for f in fields(cls)})
        cls(**value)
    elif not isinstance(value, bool):
        raise ValueError(f"{name} must be true, false or a table of {cls.__name__} fields, got {value!r}")


def _range_text(lo, hi, lo_open: bool = False, unit: str = "") -> str:
    def f(x) -> str:
        return str(x) if isinstance(x, int) else f"{x:g}"

    if lo is not None and hi is not None:
        return f" in {'(' if lo_open else '['}{f(lo)}, {f(hi)}]{unit}"
    if lo is not None:
        return f" {'>' if lo_open else '>='} {f(lo)}{unit}"
    if hi is not None:
        return f" <= {f(hi)}{unit}"
    return ""


def check_inside(path: str | Path, root: str | Path, what: str) -> Path:
    """``path`` resolved; ValueError unless it lies strictly inside ``root`` (no ``..`` or
    absolute-path escape).  ``what`` names the input, e.g. ``"--run-name '../x'"``."""
    p, r = Path(path).resolve(), Path(root).resolve()
    if p == r or r not in p.parents:
        raise ValueError(f"{what} must stay inside {str(root)!r} (it resolves to {str(p)!r})")
    return p


def check_file_name(name: str, what: str) -> str:
    """``name`` usable as one file name: non-empty, no path separator, not ``.``/``..``, no NUL."""
    if not isinstance(name, str) or not name.strip() or name in (".", "..") or any(
            c in name for c in ("/", "\\", "\0")):
        raise ValueError(f"{what} {name!r} must be a plain name (no '/', '\\\\' or '..'): it names a file")
    return name


def check_writable(path: str | Path, what: str) -> None:
    """The directory ``path`` (or, if it does not exist yet, its nearest existing ancestor) is a
    directory this process can create files in: tried with a temporary file, so a read-only
    file system or a path under a regular file is caught even for root."""
    p = Path(path).absolute()
    probe = p
    while not probe.exists():
        probe = probe.parent
    if not probe.is_dir():
        raise ValueError(f"cannot write {what} {str(path)!r}: {str(probe)!r} is not a directory")
    try:
        with tempfile.TemporaryFile(dir=probe):
            pass
    except OSError as e:
        raise ValueError(f"cannot write {what} {str(path)!r}: {e.strerror or e} ({probe})") from None


def fresh_dir(path: str | Path, what: str, force: bool = False) -> Path:
    """Check that the directory ``path`` can be written and holds nothing (or, with ``force``,
    that it may be cleared).  Returns the path; ``prepare_dir`` then creates or clears it."""
    p = Path(path)
    check_writable(p, what)
    if p.exists() and not p.is_dir():
        raise ValueError(f"{what} {str(p)!r} exists and is not a directory")
    if p.is_dir() and any(p.iterdir()) and not force:
        raise ValueError(f"{what} {str(p)!r} exists and is not empty; pass --force to replace it "
                         "or choose another name")
    return p


def prepare_dir(path: str | Path) -> Path:
    """Create ``path`` empty: an existing directory (checked by ``fresh_dir``) is removed first,
    so no file of an earlier run is left beside the new ones."""
    p = Path(path)
    if p.is_dir():
        shutil.rmtree(p)
    p.mkdir(parents=True)
    return p


def check_output_file(path: str | Path, what: str) -> Path:
    """``path`` can be written as a file: not a directory, and its directory (created later if
    missing) writable."""
    p = Path(path)
    if p.is_dir():
        raise ValueError(f"cannot write {what} {str(p)!r}: it is a directory")
    check_writable(p.parent if str(p.parent) else Path("."), what)
    return p
