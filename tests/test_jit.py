"""How the kernels are built (fjm_gym._jit): one compile per callee, loops specialised per
controller with only that controller's code and sources in them, a template refusing to compile."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from numba.core.caching import NullCache
from numba.core.errors import TypingError

from fjm_gym._jit import njit, njit_inline, placeholder, specialise

ROOT = Path(__file__).resolve().parent.parent


@njit_inline
def _scaled(x, i, flag):
    return x * i if flag else x


@njit
def _calls_with_constants(x):
    return _scaled(x, 2, True) + _scaled(x, 3, False) + _scaled(x, 4, True)


# compiled in every run (a caller served from the disk cache compiles no callee)
_scaled._cache = _calls_with_constants._cache = NullCache()


def test_a_callee_is_compiled_once_for_constant_arguments():
    # numba would compile _scaled once per literal (2/True, 3/False, 4/True): three copies of one code
    assert _calls_with_constants(1.5) == 1.5 * 2 + 1.5 + 1.5 * 4
    assert len(_scaled.overloads) == 1
    assert [str(t) for t in next(iter(_scaled.overloads))] == ["float64", "int64", "bool"]


_step = placeholder("_step", "specialise(_loop, ...)")


@njit
def _loop(x, n):
    total = 0.0
    for _ in range(n):
        total += _step(x)
    return total


@njit_inline
def _double(x):
    return 2.0 * x


@njit_inline
def _negate(x):
    return -x


def test_a_template_refuses_to_compile_and_its_specialisations_run_their_own_step():
    with pytest.raises(TypingError, match=r"_step is a placeholder .* use specialise\(_loop, \.\.\.\)"):
        _loop(1.0, 3)
    double, negate = specialise(_loop, "double", _step=_double), specialise(_loop, "negate", _step=_negate)
    assert (double(1.5, 3), negate(1.5, 3)) == (9.0, -4.5)
    assert double.py_func.__qualname__ == "_loop_double" and double.py_func.__doc__ == _loop.py_func.__doc__
    assert len(_loop.overloads) == 0  # the template itself was never compiled
    with pytest.raises(ValueError, match="names no global '_nothing'"):
        specialise(_loop, "x", _nothing=_double)
    # the cache tells specialisations apart by their name alone: a suffix is one set of globals
    assert specialise(_loop, "double", _step=_double)(1.5, 3) == 9.0
    with pytest.raises(ValueError, match="that suffix stands for other globals"):
        specialise(_loop, "double", _step=_negate)


def test_each_controllers_runner_reaches_its_own_sources_alone():
    # the stamp of a specialised runner (fjm_gym._cache) covers what it compiles, so an edit of
    # one controller recompiles that controller's loops only
    from fjm_agents.runners.closed_loop import closed_loop_kernel
    from fjm_agents.residual.residual_kernel import agent_step_for

    def reached(kernel):
        return {p.relative_to(ROOT).as_posix() for p in kernel.py_func.__fjm_reaches__ if p.is_relative_to(ROOT)}

    controllers = {"rbcfc": "agents/controllers/rbcfc.py", "cbc": "agents/controllers/cbc.py", "afcfc": "agents/controllers/afcfc.py"}
    for kind, own in controllers.items():
        for kernel in (closed_loop_kernel(kind), agent_step_for(kind)):
            files = reached(kernel)
            assert own in files and "fjm_gym/dynamics.py" in files and "agents/runners/closed_loop_step.py" in files
            # the AFCFC builds on the RBCFC's filter blocks (agents/controllers/rbcfc.py); nothing reaches the CBC but itself
            others = {f for k, f in controllers.items() if k != kind} - ({"agents/controllers/rbcfc.py"} if kind == "afcfc" else set())
            assert not files & others, (kind, sorted(files & others))


def test_the_env_kernels_reach_no_controller():
    from fjm_gym._cache import reached_sources

    for module in ("step_kernel", "vector_env", "env"):
        files = reached_sources((ROOT / "fjm_gym" / f"{module}.py").resolve())
        assert files and all(p.is_relative_to(ROOT / "fjm_gym") for p in files), module



def test_a_kernel_defined_by_exec_compiles_uncached_and_runs():
    # code run by exec (python -c, a REPL, a notebook cell pasted from the docs) has no file numba
    # can cache for: it must still compile, in each process, not fail at the decoration
    namespace: dict = {}
    exec("from fjm_gym._jit import njit, njit_inline\n"
         "@njit_inline\ndef twice(x):\n    return 2.0 * x\n"
         "@njit\ndef f(x):\n    return twice(x) + 1.0\n", namespace)
    assert namespace["f"](3.0) == 7.0
    assert not namespace["f"]._cache.__class__.__name__.startswith("Project")
