"""What a process says while numba compiles this project's kernels.

A kernel is compiled at its first call in a process whose cache does not hold it (a new machine, a
new version, an edited source): for seconds, with nothing else happening. When a compile of one of
our kernels has run for :data:`ANNOUNCE_AFTER` seconds, one line on stderr says so (once per
process), with the time it took on the project's machine where that is known
(``compile_estimates.json`` beside this module, written by ``python benchmarks/bench_compile.py``);
a compile that is expected to take longer than :data:`BAR_AFTER` seconds (or of unknown length) then shows a progress bar
of the kernels compiled (tqdm, on stderr, only on a terminal). ``FJM_GYM_QUIET=1`` silences both,
``FJM_GYM_NOTICE_AFTER`` sets the seconds before the line; ``fjm-compile`` compiles ahead with a bar
of its own (:func:`quiet`).
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import sys
import threading
import time
from pathlib import Path
from typing import Any, Iterator

from numba.core import event

from fjm_gym._cache import CACHING, PACKAGES as _PACKAGES

__all__ = ["ANNOUNCE_AFTER", "BAR_AFTER", "estimate", "quiet", "observe", "CompileObserver"]



def _notice_after() -> float:
    text = os.environ.get("FJM_GYM_NOTICE_AFTER", "") or "1"
    try:
        seconds = float(text)
    except ValueError:
        seconds = math.nan
    if not seconds >= 0:
        raise ValueError(f"FJM_GYM_NOTICE_AFTER must be a number of seconds >= 0, got {text!r}")
    return seconds


#: Seconds a compile runs before the line on stderr appears (``FJM_GYM_NOTICE_AFTER`` sets it).
ANNOUNCE_AFTER = _notice_after()
#: Expected seconds beyond which the progress bar is shown too.
BAR_AFTER = 5.0
_ESTIMATES_FILE = Path(__file__).with_name("compile_estimates.json")


def _load_estimates() -> dict[str, dict[str, float]]:
    try:
        return json.loads(_ESTIMATES_FILE.read_text())["kernels"]
    except (OSError, ValueError, KeyError):
        return {}


_ESTIMATES = _load_estimates()


def estimate(name: str) -> dict[str, float] | None:
    """The cold compile of the kernel ``name`` (its qualified name) on the project's machine:
    ``{"seconds": ..., "kernels": ...}`` (the kernels compiled with it), or None if not measured."""
    return _ESTIMATES.get(name)


def _ours(dispatcher: Any) -> bool:
    module = getattr(getattr(dispatcher, "py_func", None), "__module__", "") or ""
    return module.partition(".")[0] in _PACKAGES


class CompileObserver(event.Listener):
    """Follows numba's compile events: the top-level compiles of our kernels (those not compiled
    inside another's), the kernels compiled within each, and what the process is told."""

    def __init__(self) -> None:
        self.depth = 0
        self.announced = False
        self.quiet = os.environ.get("FJM_GYM_QUIET", "") not in ("", "0")
        self.current: str | None = None  # the top-level kernel being compiled
        self.started = 0.0
        self.timer: threading.Timer | None = None
        self.bar: Any = None
        self.lock = threading.Lock()
        #: Every top-level compile of ours so far: (qualified name, seconds, kernels compiled within).
        self.log: list[tuple[str, float, int]] = []
        self._within = 0

    # -- numba's events ---------------------------------------------------------------------------
    def on_start(self, ev: event.Event) -> None:
        self.depth += 1
        dispatcher = ev.data["dispatcher"]
        if self.depth == 1 and _ours(dispatcher):
            self.current = dispatcher.py_func.__qualname__
            self.started = time.perf_counter()
            self._within = 0
            if not self.quiet and not self.announced:
                self.timer = threading.Timer(ANNOUNCE_AFTER, self._announce)
                self.timer.daemon = True
                self.timer.start()
        elif self.bar is not None and _ours(dispatcher):
            self.bar.set_postfix_str(dispatcher.py_func.__qualname__, refresh=False)

    def on_end(self, ev: event.Event) -> None:
        self.depth -= 1
        if self.current is None:
            return
        if self.depth >= 1:
            if _ours(ev.data["dispatcher"]):
                self._within += 1
                with self.lock:
                    if self.bar is not None:
                        self.bar.update(1)
            return
        if self.timer is not None:
            self.timer.cancel()
            self.timer = None
        with self.lock:
            if self.bar is not None:
                self.bar.close()
                self.bar = None
        self.log.append((self.current, time.perf_counter() - self.started, self._within))
        self.current = None

    # -- what the process is told -----------------------------------------------------------------
    def _announce(self) -> None:
        with self.lock:
            name = self.current
            if name is None or self.announced:
                return
            self.announced = True
            known = estimate(name)
            how_long = f"~{known['seconds']:.0f} s" if known else "seconds to a minute"
            if CACHING:
                print(f"fjm-gym: compiling kernels for this machine, first run only ({how_long}; "
                      f"`fjm-compile` does it ahead)", file=sys.stderr, flush=True)
            else:  # NUMBA_DISABLE_CACHE or no writable cache location
                print(f"fjm-gym: compiling kernels ({how_long}); caching is off, so every process "
                      f"compiles them again", file=sys.stderr, flush=True)
            if known is None or known["seconds"] >= BAR_AFTER:
                from tqdm import tqdm  # a core dependency

                self.bar = tqdm(total=int(known["kernels"]) if known else None, initial=self._within,
                                desc="fjm-gym: compiling", unit="kernel", file=sys.stderr, leave=False,
                                disable=None)  # None: shown on a terminal only


_OBSERVER = CompileObserver()
event.register("numba:compile", _OBSERVER)


def observe() -> CompileObserver:
    """The process's observer (its :attr:`CompileObserver.log` of top-level compiles)."""
    return _OBSERVER


@contextlib.contextmanager
def quiet() -> Iterator[CompileObserver]:
    """No line and no bar within the block (a caller showing progress of its own)."""
    before = _OBSERVER.quiet
    _OBSERVER.quiet = True
    try:
        yield _OBSERVER
    finally:
        _OBSERVER.quiet = before
