"""The controllers the package knows, each declared once by its own module.

A controller is one module: its class (a :class:`fjm_agents.controllers.policy.ReferencePolicy`), its compiled
step and one :class:`ControllerSpec` that says everything else the package needs of it: its name
and id, its records (its internal states and constants, from which
:class:`fjm_agents.controllers.records.ControllerRecords` builds every record that nests them), its step as
the compiled closed loops call it, its label and colour in tables and figures, its ``fjm-tune``
search space, what it needs from the sensor. Registering the spec (:func:`register`; the package's
own controllers are registered in ``fjm_agents/controllers/__init__.py``) is all it takes for the loops
(compiled for it alone, :func:`fjm_agents.runners.closed_loop.closed_loop_kernel`), ``make_policy``,
FJMResidual-v0's ``base``, ``run_batch``, ``fjm-sweep``, ``fjm-tune``, ``fjm-benchmark`` and
``fjm-compile`` to know it ("Add a controller" in the documentation walks through one).
"""

from __future__ import annotations

import functools
from types import MappingProxyType
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from fjm_agents.controllers.records import ControllerRecords, Field

__all__ = ["ControllerSpec", "register", "spec_of", "spec_by_id", "controller_names", "REGISTRY", "POLICIES", "NONE",
           "make_policy"]


@dataclass(frozen=True, eq=False)
class ControllerSpec:
    """One controller, as the package knows it.

    :param name: its name everywhere (``make_policy(name)``, ``base=name``, ``--controllers``), an
        identifier in lower case.
    :param id: its id in the compiled records (``run.kind``, FJMResidual-v0's ``g.kind``), unique.
    :param label: its name in tables and figures.
    :param step: its compiled step as the closed loops call it,
        ``step(s, c, x, sin_x1, r, alpha1_residual, torque_residual, u_max, signals) -> torque``
        (N·m): ``s`` its state record, ``c`` its constants record, ``x`` the measured state (NaN for
        what is not measured), ``sin_x1`` ``sin x[0]`` when ``measured_sin`` (without it, a value not to be read), ``r`` the
        reference ``[y_d … y_d⁽⁴⁾]``, the residuals on α1 and on the torque, ``u_max`` the torque of
        the action 1 and ``signals`` whether to write the plotted signals (the action and the torques
        always). It writes the float32 action into ``s.sig.action`` (:func:`fjm_agents.controllers.signals.apply_torque`).
    :param policy: its class, a :class:`fjm_agents.controllers.policy.ReferencePolicy` with ``kind = name``
        (None only for the residual alone, :data:`NONE`).
    :param internal: its internal states, fields ``(name, dtype, shape, unit, meaning)`` of its
        state after the signals (:func:`fjm_agents.controllers.records.state_fields`).
    :param constants: its constants, fields of its constants record.
    :param measured_sin: the step uses ``sin`` of the measured ``q``: the closed loop computes it
        (once, shared with the plant's first RK4 stage when the measurement is exact).
    :param k1_law: its first virtual control is ``α1 = −k1 e1 + ẏ_d`` with a gain ``k1``
        (FJMResidual-v0's ``residual="k1-scale"`` scales it).
    :param paper: one of the paper's Section 5 controllers (``fjm-reproduce`` runs them).
    :param color: its colour in figures (a matplotlib colour).
    :param search_space: its ``fjm-tune`` search space: gain -> ``(low, high)`` (log-uniform) or a
        list of choices; its default gains lie inside.
    """

    name: str
    id: int
    label: str
    step: Any
    policy: type | None = None
    internal: Sequence[Field] = ()
    constants: Sequence[Field] = (("unused", np.float64, (), "", "a controller without constants"),)
    measured_sin: bool = False
    k1_law: bool = False
    paper: bool = False
    color: str = "tab:gray"
    search_space: Mapping[str, Any] = field(default_factory=dict)

    @functools.cached_property
    def records(self) -> ControllerRecords:
        """Its record dtypes and those that nest them."""
        return ControllerRecords(self.internal, self.constants)

    def __repr__(self) -> str:
        return f"ControllerSpec({self.name!r}, id={self.id})"


_REGISTRY: dict[str, ControllerSpec] = {}
#: name -> spec, in the order registered (read-only: :func:`register` adds to it, with its checks).
REGISTRY: Mapping[str, ControllerSpec] = MappingProxyType(_REGISTRY)


def register(spec: ControllerSpec) -> ControllerSpec:
    """Make ``spec`` known to the package (again: a no-op for the same spec).

    :raises ValueError: a name or id another spec has, a name that is not a lower-case
        identifier, or an id that is not an int in [0, 2**31); :raises TypeError: a ``policy`` that is not a ReferencePolicy of that ``kind``.
    """
    if not isinstance(spec, ControllerSpec):
        raise TypeError(f"spec must be a ControllerSpec, got {type(spec).__name__}")
    if not (isinstance(spec.name, str) and spec.name.isidentifier() and spec.name == spec.name.lower()):
        raise ValueError(f"a controller's name must be a lower-case identifier, got {spec.name!r}")
    if not (isinstance(spec.id, int) and not isinstance(spec.id, bool) and 0 <= spec.id < 2**31):
        raise ValueError(f"{spec.name}: a controller's id must be an int in [0, 2**31), got {spec.id!r}")
    for other in REGISTRY.values():
        if other is spec:
            return spec
        if other.name == spec.name or other.id == spec.id:
            raise ValueError(f"{spec!r}: {other!r} has its name or id already")
    if spec.policy is not None and not (isinstance(spec.policy, type) and getattr(spec.policy, "kind", None) == spec.name
                                        and callable(getattr(spec.policy, "predict", None))):
        raise TypeError(f"{spec!r}: policy must be a ReferencePolicy subclass with kind = {spec.name!r}, "
                        f"got {spec.policy!r}")
    _REGISTRY[spec.name] = spec
    return spec


def spec_of(name: str) -> ControllerSpec:
    """The registered controller ``name``; ``ValueError`` naming the known ones otherwise."""
    try:
        return REGISTRY[name]
    except (KeyError, TypeError):
        raise ValueError(f"unknown controller {name!r}; allowed: {sorted(REGISTRY)}") from None


def spec_by_id(kind: int) -> ControllerSpec:
    """The registered controller of id ``kind``."""
    for spec in REGISTRY.values():
        if spec.id == kind:
            return spec
    raise ValueError(f"no controller has id {kind!r}; the ids: {sorted(s.id for s in REGISTRY.values())}")


def controller_names(*, paper: bool = False, k1_law: bool = False, base_none: bool = False) -> tuple[str, ...]:
    """The registered controllers' names, in their order: every one with a policy (``paper``: the
    paper's only; ``k1_law``: those with an α1 = −k1 e1 + ẏ_d law), and with ``base_none`` also
    ``"none"`` (FJMResidual-v0's residual alone)."""
    names = tuple(s.name for s in REGISTRY.values() if s.policy is not None and (s.paper or not paper)
                  and (s.k1_law or not k1_law))
    return names + (NONE.name,) if base_none else names


class _Policies(Mapping):
    """Name -> class of every registered controller, read from :data:`REGISTRY` at each use (a
    controller registered later is in it)."""

    def __getitem__(self, name: str) -> type:
        spec = REGISTRY.get(name) if isinstance(name, str) else None
        if spec is None or spec.policy is None:
            raise KeyError(name)
        return spec.policy

    def __iter__(self) -> Iterator[str]:
        return iter(controller_names())

    def __len__(self) -> int:
        return len(controller_names())

    def __repr__(self) -> str:
        return f"POLICIES({dict(self)!r})"


#: Name -> class of the registered controllers (``make_policy``'s names).
POLICIES: Mapping[str, type] = _Policies()


def _none_spec() -> ControllerSpec:
    from fjm_agents.controllers.signals import residual_only_step

    return ControllerSpec(name="none", id=3, label="residual alone", step=residual_only_step)


#: No base controller (FJMResidual-v0's ``base="none"``): the torque is the residual alone.
NONE = register(_none_spec())


def make_policy(name: str, env=None, **kwargs):
    """Build a reference policy by name (a key of :data:`POLICIES`: ``rbcfc``, ``cbc``, ``afcfc``,
    ``ladrc``, and any controller registered with :func:`register`)."""
    if not isinstance(name, str) or name not in POLICIES:
        raise ValueError(f"unknown controller {name!r}; allowed: {sorted(POLICIES)}")
    return POLICIES[name](env, **kwargs)
