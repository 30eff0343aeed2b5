"""The memory bound of the runners: what a run will allocate is estimated before it starts.

Every runner that allocates per control step or per episode estimates its memory before it
allocates anything, and refuses a run whose estimate exceeds :func:`memory_bound` with a
``ValueError`` that names the argument (or the command's flag) and both figures:

* :func:`fjm_agents.runners.closed_loop.simulate`: its recording, :data:`fjm_agents.runners.closed_loop.SIMULATE_BYTES_PER_STEP`
  per step (besides its fixed :data:`fjm_agents.runners.closed_loop.MAX_STEPS`);
* :func:`fjm_agents.runners.batch.run_batch`: its recordings, time-only tables, noise blocks and metrics
  table (:func:`fjm_agents.runners.batch.batch_memory`);
* the commands ``fjm-sweep``, ``fjm-tune``, ``fjm-benchmark``, ``fjm-reproduce`` and ``fjm-train``
  check their flags against the same bound before any work.

The bound is the memory this machine has: its physical memory (``os.sysconf``), or the memory
limit of this process's control group (a container) where that is lower; where neither can be
read, :data:`FALLBACK_BOUND`. A run within the bound may still not fit beside what else runs;
the bound catches the runs that cannot fit at all.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

__all__ = ["FALLBACK_BOUND", "memory_bound", "check_memory", "format_bytes"]

#: The bound where the machine's memory cannot be read (bytes): 64 GiB.
FALLBACK_BOUND = 64 * 2**30

#: Control-group memory limits (v2, v1); a value beyond the physical memory means "no limit".
_CGROUP_LIMITS = (Path("/sys/fs/cgroup/memory.max"), Path("/sys/fs/cgroup/memory/memory.limit_in_bytes"))


def _physical_memory() -> int | None:
    try:
        pages, size = os.sysconf("SC_PHYS_PAGES"), os.sysconf("SC_PAGE_SIZE")
    except (AttributeError, ValueError, OSError):  # not a POSIX system
        return None
    return pages * size if pages > 0 and size > 0 else None


def _cgroup_limit() -> int | None:
    for path in _CGROUP_LIMITS:
        try:
            text = path.read_text().strip()
        except OSError:
            continue
        if text.isdigit():
            return int(text)
    return None


def _bound_and_source() -> tuple[int, str]:
    physical, limit = _physical_memory(), _cgroup_limit()
    if limit is not None and (physical is None or limit < physical):
        return limit, "this process's control-group memory limit"
    if physical is not None:
        return physical, "this machine's physical memory"
    return FALLBACK_BOUND, "the bound where the machine's memory cannot be read"


def memory_bound() -> int:
    """The memory bound (bytes): this machine's physical memory, or its control-group limit
    where lower, else :data:`FALLBACK_BOUND`."""
    return _bound_and_source()[0]


def format_bytes(n: float) -> str:
    """``n`` bytes in binary units: ``"3.7 GiB"``, ``"92 PiB"``."""
    if not math.isfinite(n):
        return f"{n} B"
    for unit in ("B", "KiB", "MiB", "GiB", "TiB", "PiB"):
        if abs(n) < 1024 or unit == "PiB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.3g} {unit}"
        n /= 1024
    raise AssertionError("unreachable")


def check_memory(needed: float, what: str, advice: str = "") -> None:
    """Refuse a run whose estimated memory exceeds :func:`memory_bound`.

    :param needed: the run's estimate (bytes).
    :param what: the run, naming its arguments or flags (the message's start), e.g.
        ``"run_batch with n_steps=10**15, record_every=1"``.
    :param advice: what to change, appended to the message.
    :raises ValueError: when ``needed`` exceeds the bound; the message names ``what``, the
        estimate and the bound.
    """
    bound, source = _bound_and_source()
    if needed > bound:
        raise ValueError(f"{what} needs an estimated {format_bytes(needed)} of memory, more than the memory bound "
                         f"of {format_bytes(bound)} ({source})" + (f"; {advice}" if advice else ""))
