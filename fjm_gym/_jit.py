"""One place that decides how the compiled kernels are built."""

from __future__ import annotations

import os
import types as pytypes
from pathlib import Path
from typing import Any, Callable

import numba
from numba.core import errors, types
from numba.core.registry import CPUDispatcher
from numba.extending import overload

# Before any kernel is decorated: where they are cached, and a freshness stamp covering the
# sources each kernel may inline or read (numba's own covers only the file defining it).
from fjm_gym._cache import CACHING, project_cache, reached_sources
import fjm_gym._feedback  # noqa: F401  (registers the line on stderr while kernels compile)

__all__ = ["njit", "njit_inline", "njit_parallel", "Kernel", "specialise", "placeholder"]


class Kernel(CPUDispatcher):
    """numba's dispatcher, typing the calls from other kernels without literal arguments.

    Numba compiles a callee once per literal value of a constant argument (``signals=True``, a
    filter's index ``0``, ``1``, ``2``): a separate specialisation each, with the same code once
    LLVM has inlined it and propagated the constant. Typing such a call as the plain type
    (``bool``, ``int64``) compiles the callee once; LLVM still sees the constant after inlining.
    """

    def get_call_template(self, args: tuple, kws: dict) -> Any:
        return super().get_call_template(tuple(types.unliteral(a) for a in args),
                                         {k: types.unliteral(v) for k, v in kws.items()})


def _decorator(**options: Any) -> Callable:
    decorate = numba.njit(cache=CACHING, nogil=True, error_model="numpy", **options)
    uncached = numba.njit(cache=False, nogil=True, error_model="numpy", **options)

    def wrap(function: Callable) -> Kernel:
        try:
            kernel = decorate(function)
        except RuntimeError:  # numba has no cache for its source (code run by exec): compiled in each process
            kernel = uncached(function)
        else:
            cache = project_cache(function)  # safe for processes sharing the cache (fjm_gym._cache)
            if cache is not None:
                kernel._cache = cache
        kernel.__class__ = Kernel  # the same object layout: numba's class with one method replaced
        kernel.decorator = wrap
        return kernel
    return wrap


def _reaches(function: Callable) -> frozenset:
    """The sources a kernel's Python function may reach (:func:`fjm_gym._cache.reached_sources`
    of its file, or what :func:`specialise` recorded)."""
    recorded = getattr(function, "__fjm_reaches__", None)
    if recorded is not None:
        return recorded
    return frozenset(reached_sources(Path(os.path.realpath(function.__code__.co_filename))))


#: (module, template, suffix) -> the globals that suffix stands for (see :func:`specialise`).
_SPECIALISED: dict[tuple[str, str, str], tuple] = {}


def _identity(value: Any) -> str:
    """What a global stands for, as the cache would have to tell it apart."""
    function = getattr(value, "py_func", value)
    if hasattr(function, "__code__"):
        return f"{function.__module__}.{function.__qualname__}"
    return repr(value)


def specialise(kernel: Kernel, suffix: str, decorate: Callable | None = None, **kernels: Kernel) -> Kernel:
    """A copy of ``kernel`` in which the global names ``kernels`` stand for the kernels given: the
    same source, compiled (and cached) apart under the name ``<name>_<suffix>``.

    A loop written once for any controller names the controller's step as a global, and each
    controller gets its own compiled loop with only its own code in it: a run compiles what it
    uses, not every controller's branch. The copy's cache stamp covers the sources of ``kernel``'s
    module and those the given kernels reach, so that an edit of one controller recompiles its
    loops alone (:mod:`fjm_gym._cache`).

    :param kernel: a kernel made with :data:`njit`, :data:`njit_inline` or :data:`njit_parallel`,
        or a plain function (compiled as :data:`njit`).
    :param suffix: a name for the specialisation (an identifier), e.g. the controller's name.
    :param decorate: how to compile the copy (:data:`njit_parallel`, …); None: as ``kernel``.
    :param kernels: global name -> the kernel it names in the copy (or a constant: a bool or a
        number is compiled in as such, and its branches are pruned; a numba type).
    """
    function = getattr(kernel, "py_func", kernel)
    decorate = decorate or getattr(kernel, "decorator", njit)
    for name in kernels:
        if name not in function.__code__.co_names:
            raise ValueError(f"{function.__qualname__} names no global {name!r}; its globals: "
                             f"{', '.join(sorted(function.__code__.co_names))}")
    # numba's cache keys a kernel by its code and name, not its globals: one suffix, one set of them
    what = tuple(sorted((k, _identity(v)) for k, v in kernels.items()))
    key = (function.__module__, function.__qualname__, suffix)
    if _SPECIALISED.setdefault(key, what) != what:
        raise ValueError(f"specialise({function.__qualname__}, {suffix!r}): that suffix stands for other globals "
                         f"already ({_SPECIALISED[key]}); give each set of globals a suffix of its own")
    namespace = dict(function.__globals__)
    namespace.update(kernels)
    name = f"{function.__name__}_{suffix}"
    clone = pytypes.FunctionType(function.__code__, namespace, name, function.__defaults__, function.__closure__)
    clone.__qualname__ = name
    clone.__module__ = function.__module__
    clone.__doc__ = function.__doc__
    code = [getattr(k, "py_func", k) for k in kernels.values()]
    clone.__fjm_reaches__ = _reaches(function).union(*(_reaches(f) for f in code if hasattr(f, "__code__")))
    return decorate(clone)


def placeholder(name: str, use: str) -> Callable:
    """A global name that a kernel written for any controller calls and :func:`specialise`
    replaces; compiling the kernel without replacing it is an error saying ``use``.

    :param name: the global's name (for the message).
    :param use: what to call instead, e.g. ``"closed_loop_step_for(kind)"``.
    """
    def stub(*args: Any) -> Any:
        raise NotImplementedError(f"{name} is a placeholder: use {use}")

    stub.__name__ = stub.__qualname__ = name

    @overload(stub)
    def _refuse(*args: Any) -> None:
        raise errors.TypingError(f"{name} is a placeholder in a kernel written for any controller: use {use}")
    return stub


#: Every kernel is compiled once, cached on disk (:mod:`fjm_gym._cache`: ``__pycache__`` by
#: default, ``FJM_GYM_CACHE_DIR`` if set) and reused by the env, the controllers, the batch
#: simulator and the tests; an edit of a source recompiles the kernels that reach it.
#: ``error_model="numpy"`` keeps IEEE semantics (1/0 → inf) so a diverging run is caught by the
#: finiteness check, not an exception.
njit = _decorator()

#: For the kernels a step is built of (an RK4 stage, a disturbance term loop, a controller's
#: building blocks): compiled once each and inlined by LLVM into every caller (``alwaysinline``),
#: because a numba call that is not inlined passes its results through memory and a status code,
#: which costs more than these kernels' arithmetic. Inlining at numba-IR level instead
#: (``inline="always"``) runs as fast but types the whole tree again inside every caller, which
#: made a cold start minutes long (``python benchmarks/bench_compile.py``). Same numbers as a
#: call: no fast-math, same operations.
njit_inline = _decorator(forceinline=True)

#: For loops over independent copies (the vector env): ``prange`` runs them on all cores.
njit_parallel = _decorator(parallel=True)


