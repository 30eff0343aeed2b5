"""One place that decides how the compiled kernels are built."""

from __future__ import annotations

import numba

#: Every kernel is compiled once, cached on disk (``__pycache__``) and reused by the env,
#: the controllers, the batch simulator and the tests. ``error_model="numpy"`` keeps IEEE
#: semantics (1/0 → inf) so a diverging run is caught by the finiteness check, not an exception.
njit = numba.njit(cache=True, nogil=True, error_model="numpy")
