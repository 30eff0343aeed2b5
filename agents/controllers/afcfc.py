"""AFCFC: the adaptive fuzzy command-filtered controller (53), after the paper's ref. [30].

The paper prints the structure (53) but leaves l1, r, r̄, the fuzzy basis ψ1, the compensation
dynamics behind v_i and θ̂(0) to ref. [30], which we do not have (reading note 13). Every choice
made here is a named argument:

* errors as in the RBCFC: ``e1 = x1 − y_d``, ``e_{i+1} = x_{i+1} − z_i``, ``v_i = e_i − ξ_i``;
* ``M`` of (53) is the link inertia I and ``B`` a motor viscous damping (0 in this plant);
* compensation: the structure of (16) with the normalised model of (53) (rates
  ``k1, k2, k3, k4``, coupling ``K/I``), i.e. ``ξ̇2 = −k2 ξ2 + (K/I)(ξ3 + z2 − α2)``, ξ(0) = 0
  (:mod:`fjm_agents.blocks.compensation`, the same block as the RBCFC's);
* the three command filters are the RBCFC's (:mod:`fjm_agents.blocks.command_filter`), started at zero;
* ψ1: :mod:`fjm_agents.blocks.fuzzy` (inputs x1, x2; ``n_mf`` Gaussian sets each);
* ``θ̂̇ = r v2² ψᵀψ / (2 l1²) − r̄ θ̂``, integrated exactly over the period with its input held.

The laws, as printed:

``α1 = −k1 e1 + ẏ_d``
``α2 = (I/K)(−k2 e2 − v2/2 − e1 + z1d − v2 θ̂ ψᵀψ/(2 l1²))``
``α3 = −k3 e3 − (K/I) e2 + z2d``
``u  = B (e4 + z3) + K (e3 + z2 − e1 − y_d) + J (−k4 e4 − e3 + z3d)``
"""

from __future__ import annotations

import math

import numpy as np

from fjm_agents.blocks.command_filter import command_filter_matrices
from fjm_agents.blocks.compensation import compensation_matrices
from fjm_agents.blocks.fuzzy import psi_squared_norm
from fjm_agents.controllers.policy import ReferencePolicy
from fjm_agents.controllers.presets import accepts_preset
from fjm_agents.controllers.rbcfc import FILTER_STATES, advance_filters_and_compensation, scf_output_step
from fjm_agents.controllers.records import Field
from fjm_agents.controllers.registry import ControllerSpec
from fjm_agents.controllers.signals import apply_torque
from fjm_gym._jit import njit, njit_inline

__all__ = ["AFCFC", "afcfc_act", "afcfc_step", "AFCFC_STATES", "AFCFC_CONSTANTS", "SPEC"]

#: The AFCFC's internal states (its state record: the signals, these, ``fresh``).
AFCFC_STATES: tuple[Field, ...] = (
    *FILTER_STATES,
    ("theta_hat", np.float64, (), "1", "the adaptive parameter θ̂"),
)
#: The AFCFC's constants (:class:`fjm_agents.controllers.afcfc.AFCFC`).
AFCFC_CONSTANTS: tuple[Field, ...] = (
    ("k1", np.float64, (), "1/s", "gain k1 of (53)"),
    ("k2", np.float64, (), "1/s", "k2"),
    ("k3", np.float64, (), "1/s", "k3"),
    ("k4", np.float64, (), "1/s", "k4"),
    ("K", np.float64, (), "N·m/rad", "nominal joint stiffness"),
    ("I", np.float64, (), "kg·m²", "nominal link inertia (M of (53))"),
    ("J", np.float64, (), "kg·m²", "nominal motor inertia"),
    ("B", np.float64, (), "N·m·s/rad", "motor viscous damping of (53)"),
    ("l1", np.float64, (), "1", "fuzzy design constant l1"),
    ("r", np.float64, (), "1", "adaptation gain r"),
    ("r_bar", np.float64, (), "1/s", "σ-modification leakage r̄"),
    ("theta0", np.float64, (), "1", "θ̂(0)"),
    ("n_mf", np.int64, (), "", "Gaussian membership functions per input"),
    ("span1", np.float64, (), "rad", "the sets' centres on q span ±span1"),
    ("sigma1", np.float64, (), "rad", "the sets' width on q"),
    ("span2", np.float64, (), "rad/s", "the sets' centres on q̇ span ±span2"),
    ("sigma2", np.float64, (), "rad/s", "the sets' width on q̇"),
    ("dt", np.float64, (), "s", "control period"),
    ("scf", np.float64, (6,), "", "the command filters' ZOH matrices (fjm_agents.blocks.command_filter)"),
    ("comp", np.float64, (28,), "", "the compensation system's ZOH matrices (fjm_agents.blocks.compensation)"),
)




#: Upper bound of ``n_mf``: each control step evaluates 2·n_mf Gaussians.
MAX_N_MF = 1000


def _pair(name: str, value: object) -> tuple[float, float]:
    """``value`` as a pair of real numbers (x1, x2), or an error naming ``name``."""
    if isinstance(value, (str, bytes)) or not hasattr(value, "__len__") or len(value) != 2:
        raise TypeError(f"{name} must be a pair (x1, x2) of numbers > 0, got {value!r}")
    for v in value:
        if isinstance(v, bool) or not isinstance(v, (int, float, np.number)):
            raise TypeError(f"{name} must be a pair (x1, x2) of numbers > 0, got {value!r}")
    return float(value[0]), float(value[1])


@njit
def afcfc_act(s, c, x, r, alpha1_residual, torque_residual, u_max):
    """One control step of (53); returns the applied torque (N·m). ``s`` is the controller's
    state record, ``c`` its constants record (:data:`AFCFC_CONSTANTS`)."""
    k = c
    if s.fresh == 1:
        s.theta_hat = k.theta0
    fresh = s.fresh == 1
    s.fresh = 0
    K, I, J = k.K, k.I, k.J
    k_over_i = K / I
    theta = s.theta_hat
    l1sq2 = 2.0 * k.l1 * k.l1
    psi2 = psi_squared_norm(x[0], x[1], k.n_mf, k.span1, k.sigma1, k.span2, k.sigma2)
    xi = s.xi
    xi1, xi2, xi3, xi4 = xi[0], xi[1], xi[2], xi[3]
    z = s.z

    e1 = x[0] - r[0]
    v1 = e1 - xi1
    a1 = -k.k1 * e1 + r[1] + alpha1_residual
    z1, z1d = scf_output_step(z, fresh, False, 0, a1)
    e2 = x[1] - z1
    v2 = e2 - xi2
    a2 = (-k.k2 * e2 - 0.5 * v2 - e1 + z1d - v2 * theta * psi2 / l1sq2) / k_over_i
    z2, z2d = scf_output_step(z, fresh, False, 1, a2)
    e3 = x[2] - z2
    v3 = e3 - xi3
    a3 = -k.k3 * e3 - k_over_i * e2 + z2d
    z3, z3d = scf_output_step(z, fresh, False, 2, a3)
    e4 = x[3] - z3
    v4 = e4 - xi4
    u_cmd = k.B * (e4 + z3) + K * (e3 + z2 - e1 - r[0]) + J * (-k.k4 * e4 - e3 + z3d)
    u = apply_torque(s, u_cmd, torque_residual, u_max)

    sig = s.sig
    sig.alpha1, sig.alpha2, sig.alpha3 = a1, a2, a3
    sig.z1, sig.z1d, sig.z2, sig.z2d, sig.z3, sig.z3d = z1, z1d, z2, z2d, z3, z3d
    sig.e1, sig.e2, sig.e3, sig.e4 = e1, e2, e3, e4
    sig.v1, sig.v2, sig.v3, sig.v4 = v1, v2, v3, v4
    sig.xi1, sig.xi2, sig.xi3, sig.xi4 = xi1, xi2, xi3, xi4
    sig.theta_hat = theta

    # θ̂̇ = a − r̄ θ̂ with a held: exact over the period.
    drive = k.r * v2 * v2 * psi2 / l1sq2
    rbar = k.r_bar
    decay = math.exp(-rbar * k.dt)
    s.theta_hat = decay * theta + (1.0 - decay) * drive / rbar
    advance_filters_and_compensation(s, k.scf, k.comp, a1, a2, a3)
    return u


@njit_inline
def afcfc_step(s, c, x, sin_x1, r, alpha1_residual, torque_residual, u_max, signals):
    """:func:`afcfc_act` as the closed loops call a controller's step (the RBCFC's arguments: the
    AFCFC computes what it needs itself and writes its signals always)."""
    return afcfc_act(s, c, x, r, alpha1_residual, torque_residual, u_max)



class AFCFC(ReferencePolicy):
    """Adaptive fuzzy command-filtered controller (53), reconstructed (see the module docstring).

    :param env: an FJM env (or wrapper): nominal parameters, ``dt`` and ``u_max`` come from it.
    :type preset: str | None
    :param preset: a gain preset's name (:mod:`fjm_agents.controllers.presets`, e.g. ``"tuned-2Nm"``): its gains
        replace the defaults below; gains given explicitly override the preset's.
    :param k1: gain (Section 5.2: 7).
    :param k2: gain (25).
    :param k3: gain (8).
    :param k4: gain (8).
    :param omega_n: command-filter bandwidth (1100 rad/s, as the RBCFC's).
    :param zeta: command-filter damping (0.8).
    :param l1: fuzzy design constant l1 (our choice: 1.0).
    :param r: adaptation gain r (our choice: 10).
    :param r_bar: σ-modification leakage r̄ (our choice: 0.1 1/s).
    :param theta0: θ̂(0) (our choice: 0).
    :param n_mf: Gaussian membership functions per input (our choice: 5).
    :param span: centres of the sets on x1 span ±span[0] rad, on x2 ±span[1] rad/s ((1, 2)).
    :param sigma: widths of the sets on x1 and x2 ((0.5, 1.0)).
    :param B: motor viscous damping in (53) (0: this plant has none).
    """

    kind = "afcfc"

    @accepts_preset
    def __init__(self, env=None, *, k1: float = 7.0, k2: float = 25.0, k3: float = 8.0, k4: float = 8.0,
                 omega_n: float = 1100.0, zeta: float = 0.8, l1: float = 1.0, r: float = 10.0,
                 r_bar: float = 0.1, theta0: float = 0.0, n_mf: int = 5, span=(1.0, 2.0), sigma=(0.5, 1.0),
                 B: float = 0.0, **model) -> None:
        super().__init__(env, **model)
        self._check_positive(k1=k1, k2=k2, k3=k3, k4=k4, omega_n=omega_n, zeta=zeta, l1=l1, r=r, r_bar=r_bar)
        if isinstance(n_mf, bool) or not isinstance(n_mf, (int, np.integer)) or not 1 <= n_mf <= MAX_N_MF:
            raise ValueError(f"n_mf must be an integer in [1, {MAX_N_MF}], got {n_mf!r}")
        span, sigma = _pair("span", span), _pair("sigma", sigma)
        self._check_positive(span_x1=span[0], span_x2=span[1], sigma_x1=sigma[0], sigma_x2=sigma[1])
        for name, v in (("theta0", theta0), ("B", B)):
            if isinstance(v, bool) or not isinstance(v, (int, float, np.number)) or not math.isfinite(v) or v < 0:
                raise ValueError(f"{name} must be a finite number >= 0, got {v!r}")
        self.gains = dict(k1=k1, k2=k2, k3=k3, k4=k4, omega_n=omega_n, zeta=zeta, l1=l1, r=r, r_bar=r_bar,
                          theta0=theta0, n_mf=n_mf, span=span, sigma=sigma, B=B)
        p = self.nominal
        constants = SPEC.records.new_constants()
        c = constants[0]  # a view: writes go into the record
        c["k1"], c["k2"], c["k3"], c["k4"] = k1, k2, k3, k4
        c["K"], c["I"], c["J"], c["B"] = p.K, p.I, p.J, B
        c["l1"], c["r"], c["r_bar"], c["theta0"] = l1, r, r_bar, theta0
        c["n_mf"], c["span1"], c["sigma1"], c["span2"], c["sigma2"] = n_mf, span[0], sigma[0], span[1], sigma[1]
        c["dt"] = self.dt
        c["scf"] = command_filter_matrices(omega_n, zeta, self.dt)
        c["comp"] = compensation_matrices((k1, k2, k3, k4), p.K / p.I, self.dt)
        self.constants = constants
        self._check_sampling()


#: The AFCFC as the package knows it (:mod:`fjm_agents.controllers.registry`).
SPEC = ControllerSpec(
    name="afcfc", id=2, label="AFCFC [30] (reconstructed)", step=afcfc_step, policy=AFCFC, internal=AFCFC_STATES,
    constants=AFCFC_CONSTANTS, k1_law=True, paper=True, color="tab:green",
    search_space={"k1": (1.0, 100.0), "k2": (2.5, 500.0), "k3": (0.8, 200.0), "k4": (0.8, 200.0),
                  "omega_n": (300.0, 5000.0), "zeta": (0.4, 1.5), "r": (0.1, 1000.0), "l1": (0.1, 10.0)})
