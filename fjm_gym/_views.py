"""Borrowed array views for hot compiled loops.

A view made by slicing (``a[i]``, ``a[2:6]``) holds a reference to its parent array, and numba
counts references with atomic operations — also every time an array is passed to an inlined
kernel. In a loop whose body is a few hundred nanoseconds of arithmetic, those operations cost
as much as the arithmetic. The views made here (``numba.carray`` on the parent's memory) carry no
reference: they are only valid while the parent array is alive, which in a kernel that received
the parent as an argument is always the case. They hold exactly the parent's numbers.

Used where a benchmark shows they matter: the episode runner
(:func:`fjm_agents.runners.closed_loop.run_closed_loop`; ``python benchmarks/bench_core.py``, figure 4, times
it with and without them) and the vector env's loop over copies.
The records of :mod:`fjm_gym.records` need none: a record taken from its array (``plants[i]``)
and its nested fields (``plant.p``, ``out.ref``) carry no reference count, so the plant's
constants, the sensor, the actuator and the true values and measurement are passed as records;
what is borrowed is the plain float64 arrays (the controller's state and constants, the state,
the noise rows, the disturbance and reference tables, the time-terms rows).
"""

from __future__ import annotations

from numba import carray, types
from numba.extending import intrinsic

from fjm_gym._jit import njit_inline

__all__ = ["borrow", "borrow_matrix", "borrow_row", "borrow_block", "borrow_span", "borrow_prefix"]


@intrinsic
def _f64_pointer(typingctx, address):
    """An integer address as a ``float64*``."""
    def codegen(context, builder, signature, args):
        return builder.inttoptr(args[0], context.get_value_type(signature.return_type))
    return types.CPointer(types.float64)(address), codegen


@njit_inline
def borrow(a):
    """All of a C-contiguous 1-D float64 array."""
    return carray(_f64_pointer(a.ctypes.data), (a.shape[0],))


@njit_inline
def borrow_span(a, start, n):
    """``a[start:start + n]`` of a C-contiguous 1-D float64 array."""
    return carray(_f64_pointer(a.ctypes.data + 8 * start), (n,))


@njit_inline
def borrow_matrix(a):
    """All of a C-contiguous 2-D float64 array."""
    return carray(_f64_pointer(a.ctypes.data), (a.shape[0], a.shape[1]))


@njit_inline
def borrow_row(a, i):
    """``a[i]`` of a C-contiguous 2-D float64 array."""
    return carray(_f64_pointer(a.ctypes.data + 8 * i * a.shape[1]), (a.shape[1],))


@njit_inline
def borrow_block(a, i, n):
    """``a[i, :n]`` of a C-contiguous 3-D float64 array."""
    return carray(_f64_pointer(a.ctypes.data + 8 * i * a.shape[1] * a.shape[2]), (n, a.shape[2]))


@intrinsic
def borrow_prefix(typingctx, record, like):
    """The first fields of ``record`` as a record of the type ``like`` (a numba record type, e.g.
    ``numba.from_dtype(records.closed_loop)`` as a global), where ``record`` begins with exactly those
    fields at the same offsets: the same memory, so that a kernel taking ``like`` records is
    compiled once for both (numba would otherwise compile it again for the longer record)."""
    if not isinstance(record, types.Record) or not isinstance(like, types.TypeRef):
        return None
    target = like.instance_type
    if not isinstance(target, types.Record):
        return None
    for name in target.fields:
        if name not in record.fields or record.typeof(name) != target.typeof(name) or \
                record.offset(name) != target.offset(name):
            return None  # a typing error: the record does not begin with those fields

    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], context.get_value_type(signature.return_type))
    return target(record, like), codegen
