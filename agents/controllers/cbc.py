"""CBC: conventional backstepping, eq. (52) of the paper (its ref. [16]).

``α1 = −k1 e1 + ẏ_d``, ``α2 = (−k2 e2 − e1 + MgL sin x1 + K x1 + I α̇1)/K``,
``α3 = −k3 e3 − K e2 + α̇2``, ``u = −k4 e4 − e3 − K (x1 − x3) + J α̇3`` with ``e1 = x1 − y_d``,
``e2 = x2 − α1``, ``e3 = x3 − α2``, ``e4 = x4 − α3``. The α̇_i are analytic, by the chain rule
along the nominal model (:mod:`fjm_agents.controllers.codegen.cbc` generates :mod:`fjm_agents.controllers.cbc_laws`); they need
``y_d`` up to its 4th derivative, which FJM-v0 observes. No observer, no filter: stateless.
"""

from __future__ import annotations

import numpy as np

from fjm_agents.controllers.cbc_laws import cbc_laws
from fjm_agents.controllers.policy import ReferencePolicy
from fjm_agents.controllers.presets import accepts_preset
from fjm_agents.controllers.records import NOMINAL_FIELDS, Field
from fjm_agents.controllers.registry import ControllerSpec
from fjm_agents.controllers.signals import apply_torque
from fjm_gym._jit import njit, njit_inline

__all__ = ["CBC", "cbc_act", "cbc_step", "CBC_CONSTANTS", "SPEC"]

#: The CBC's constants (:class:`fjm_agents.controllers.cbc.CBC`).
CBC_CONSTANTS: tuple[Field, ...] = (
    *NOMINAL_FIELDS,
    ("k1", np.float64, (), "1/s", "gain k1 of (52)"),
    ("k2", np.float64, (), "N·m·s/rad", "k2"),
    ("k3", np.float64, (), "1/s", "k3"),
    ("k4", np.float64, (), "N·m·s/rad", "k4"),
)


@njit
def cbc_act(s, c, x, r, alpha1_residual, torque_residual, u_max):
    """One control step of (52); ``alpha1_residual`` Δ is added to α1 (held: dΔ/dt = 0). ``s`` is
    the controller's state record, ``c`` its constants record (:data:`CBC_CONSTANTS`)."""
    k = c
    a1, a1d, a2, a2d, a3, a3d, u_cmd = cbc_laws(
        x[0], x[1], x[2], x[3], r[0], r[1], r[2], r[3], r[4], alpha1_residual,
        k.M, k.g, k.L, k.K, k.I, k.J, k.k1, k.k2, k.k3, k.k4,
    )
    u = apply_torque(s, u_cmd, torque_residual, u_max)
    sig = s.sig
    sig.alpha1, sig.alpha2, sig.alpha3 = a1, a2, a3
    sig.alpha1_dot, sig.alpha2_dot, sig.alpha3_dot = a1d, a2d, a3d
    sig.e1 = x[0] - r[0]
    sig.e2 = x[1] - a1
    sig.e3 = x[2] - a2
    sig.e4 = x[3] - a3
    return u


@njit_inline
def cbc_step(s, c, x, sin_x1, r, alpha1_residual, torque_residual, u_max, signals):
    """:func:`cbc_act` as the closed loops call a controller's step (the RBCFC's arguments: the
    CBC computes its ``sin x1`` itself and writes its signals always)."""
    return cbc_act(s, c, x, r, alpha1_residual, torque_residual, u_max)



class CBC(ReferencePolicy):
    """Conventional backstepping controller (52) with analytic virtual-control derivatives.

    :param env: an FJM env (or wrapper): nominal parameters, ``dt`` and ``u_max`` come from it.
    :type preset: str | None
    :param preset: a gain preset's name (:mod:`fjm_agents.controllers.presets`, e.g. ``"tuned-2Nm"``): its gains
        replace the defaults below; gains given explicitly override the preset's.
    :param k1: gain (Section 5.2: 7, as for all three controllers).
    :param k2: gain (25).
    :param k3: gain (8).
    :param k4: gain (8).
    """

    kind = "cbc"

    @accepts_preset
    def __init__(self, env=None, *, k1: float = 7.0, k2: float = 25.0, k3: float = 8.0, k4: float = 8.0,
                 **model) -> None:
        super().__init__(env, **model)
        self._check_positive(k1=k1, k2=k2, k3=k3, k4=k4)
        self.gains = dict(k1=k1, k2=k2, k3=k3, k4=k4)
        constants = SPEC.records.new_constants()
        c = constants[0]  # a view: writes go into the record
        c["M"], c["g"], c["L"], c["K"], c["I"], c["J"] = self.nominal.as_array()
        c["k1"], c["k2"], c["k3"], c["k4"] = k1, k2, k3, k4
        self.constants = constants
        self._check_sampling()


#: The CBC as the package knows it (:mod:`fjm_agents.controllers.registry`): stateless, no observer.
SPEC = ControllerSpec(
    name="cbc", id=1, label="CBC [16]", step=cbc_step, policy=CBC, constants=CBC_CONSTANTS, k1_law=False, paper=True,
    color="tab:blue", search_space={"k1": (1.0, 100.0), "k2": (2.5, 500.0), "k3": (0.8, 200.0), "k4": (0.8, 200.0)})
