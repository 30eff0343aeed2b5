"""What the commands (``fjm-reproduce``, ``fjm-benchmark``, ``fjm-sweep``, ``fjm-tune``, ``fjm-train``)
share on their command lines: argparse types that say what a flag allows, the check of an
output folder, and a missing extra as one line.

Each check runs before any work, and a bad value is one argparse-style line (``prog: error:
argument --flag: …``, exit status 2), never a traceback.
"""

from __future__ import annotations

import argparse
import math
import os
import tempfile
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path

from fjm_gym._extras import MissingExtraError, require_all

__all__ = ["integer", "number", "one_of", "folder_problem", "output_folder", "require_extras"]


def integer(low: int, high: int | None = None) -> Callable[[str], int]:
    """An argparse ``type``: an integer in ``[low, high]`` (``high`` None: no upper bound)."""
    allowed = f"an integer >= {low}" if high is None else f"an integer in [{low}, {high}]"

    def check(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be {allowed}, got {text!r}") from None
        if value < low or (high is not None and value > high):
            raise argparse.ArgumentTypeError(f"must be {allowed}, got {value}")
        return value
    return check


def number(low: float, high: float = math.inf, *, low_open: bool = False) -> Callable[[str], float]:
    """An argparse ``type``: a finite float in ``[low, high]`` (``(low, high]`` with ``low_open``)."""
    allowed = f"a finite number {'>' if low_open else '>='} {low:g}" if high == math.inf else \
        f"a number in {'(' if low_open else '['}{low:g}, {high:g}]"

    def check(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be {allowed}, got {text!r}") from None
        if not math.isfinite(value) or value < low or (low_open and value == low) or value > high:
            raise argparse.ArgumentTypeError(f"must be {allowed}, got {text}")
        return value
    return check


def one_of(options: Sequence[str] | Callable[[], Sequence[str]]) -> Callable[[str], str]:
    """An argparse ``type``: one of ``options`` (unlike ``choices``, a long list is named once); a
    callable is asked at each check (a list that grows, such as the registered controllers)."""
    def check(text: str) -> str:
        allowed = options() if callable(options) else options
        if text not in allowed:
            raise argparse.ArgumentTypeError(f"must be one of {', '.join(allowed)}; got {text!r}")
        return text
    return check


def folder_problem(path: str | os.PathLike) -> str | None:
    """What stops a command from writing into the folder ``path`` (None: nothing).

    The folder (and its missing parents) is created and a temporary file written into it, as
    the command will; what this made is removed again, so a refused run leaves nothing behind.
    This finds what permission bits do not tell: an immutable folder, a read-only file system,
    a folder in ``/proc``.
    """
    folder = Path(path)
    made: list[Path] = []
    try:
        if folder.exists() and not folder.is_dir():
            return "is a file, not a folder"
        missing, probe = [], folder.absolute()
        while not probe.exists():
            missing.append(probe)
            probe = probe.parent
        if not probe.is_dir():
            return f"cannot be created: {probe} is a file"
        for part in reversed(missing):
            part.mkdir()
            made.append(part)
        fd, tmp = tempfile.mkstemp(prefix=".fjm-write-check-", dir=folder)
        try:
            os.write(fd, b"x")
        finally:
            os.close(fd)
            os.unlink(tmp)
    except OSError as exc:
        reason = exc.strerror or str(exc)
        if isinstance(exc, PermissionError):
            return f"is not writable ({reason})"
        return f"cannot be created or written ({reason})"
    finally:
        for part in reversed(made):
            try:
                part.rmdir()
            except OSError:
                pass
    return None


def output_folder(text: str) -> str:
    """An argparse ``type``: a folder the command can create and write (:func:`folder_problem`)."""
    problem = folder_problem(text)
    if problem is not None:
        raise argparse.ArgumentTypeError(f"{text!r} {problem}")
    return text


def require_extras(parser: argparse.ArgumentParser, needs: Iterable[tuple[str, str]]) -> None:
    """Import every ``(extra, module)`` of ``needs``; when some are missing, exit with status 2
    and one line naming every missing extra and the command that installs them."""
    try:
        require_all(needs)
    except MissingExtraError as exc:
        parser.exit(2, f"{parser.prog}: error: {exc}\n")
