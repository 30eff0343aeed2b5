"""One place that decides how the compiled kernels are built."""

from __future__ import annotations

import numba

# Before any kernel is decorated: where they are cached, and a freshness stamp covering every
# source they may inline or read (numba's own covers only the file defining each kernel).
from fjm_gym._cache import CACHING

#: Every kernel is compiled once, cached on disk (:mod:`fjm_gym._cache`: ``__pycache__`` by
#: default, ``FJM_GYM_CACHE_DIR`` if set) and reused by the env, the controllers, the batch
#: simulator and the tests; an edit of any source of ``fjm_gym`` or ``agents`` recompiles them.
#: ``error_model="numpy"`` keeps IEEE semantics (1/0 → inf) so a diverging run is caught by the
#: finiteness check, not an exception.
njit = numba.njit(cache=CACHING, nogil=True, error_model="numpy")

#: For the kernels a step is built of (an RK4 stage, a disturbance term loop, a controller's
#: building blocks): compiled once each and inlined by LLVM into every caller (``alwaysinline``),
#: because a numba call that is not inlined passes its results through memory and a status code,
#: which costs more than these kernels' arithmetic. Inlining at numba-IR level instead
#: (``inline="always"``) runs as fast but types the whole tree again inside every caller, which
#: made a cold start minutes long (``python benchmarks/bench_compile.py``). Same numbers as a
#: call: no fast-math, same operations.
njit_inline = numba.njit(cache=CACHING, nogil=True, error_model="numpy", forceinline=True)

#: For loops over independent copies (the vector env): ``prange`` runs them on all cores.
njit_parallel = numba.njit(cache=CACHING, nogil=True, error_model="numpy", parallel=True)
