"""LADRC: linear active disturbance rejection control, the textbook extended-state-observer
controller that the paper's RESO-based design descends from (Gao 2003, bandwidth
parametrisation; on a flexible joint from the link angle alone as Talole, Kolhe and Phadke 2010).

From the torque ``u`` to the link angle ``q`` the plant (1) is a chain of four integrators,
``q⁽⁴⁾ = f + b0 u`` with ``b0 = K/(I J)`` of the nominal model, where ``f`` lumps the rest: the
spring, gravity and both disturbances, whatever they are. A linear extended state observer (ESO)
estimates ``z = [q, q̇, q̈, q⃛, f]`` from the measured ``q``, with its five poles at ``−ω_o``; a state
feedback on the estimates, with its four poles at ``−ω_c``, cancels ``f`` and tracks the reference
``y_d`` with its derivatives fed forward::

    u = (k1 (y_d − ẑ1) + k2 (ẏ_d − ẑ2) + k3 (ÿ_d − ẑ3) + k4 (y_d⁽³⁾ − ẑ4) + y_d⁽⁴⁾ − ẑ5) / b0
    k1 = ω_c⁴, k2 = 4 ω_c³, k3 = 6 ω_c², k4 = 4 ω_c

The observer is discrete and exact for the sampled loop, as the RBCFC's output-feedback observers
(:mod:`fjm_agents.blocks.observers`: the same chain and gain formulas, of order five): a current
estimator, corrected with the angle read at each step (``ẑ = z⁻ + L (q − z⁻₁)``), then predicted
over the period with the torque applied (``z⁻ = Φ ẑ + Γ b0 u``, the zero-order hold of the chain),
its error's eigenvalues all at ``exp(−ω_o dt)``. It reads the link angle only, so it runs on the
full state and on encoder angles alike. On its first step it starts at the first reading with the
other states zero.

Not in the paper: the benchmark's standard classic anchor (``fjm-benchmark``, ``fjm-sweep``).
"""

from __future__ import annotations

import math

import numpy as np

from fjm_agents.blocks.observers import chain_matrices, eso_gain
from fjm_agents.controllers.policy import ReferencePolicy
from fjm_agents.controllers.presets import accepts_preset
from fjm_agents.controllers.records import Field
from fjm_agents.controllers.registry import ControllerSpec
from fjm_agents.controllers.signals import apply_torque
from fjm_gym._jit import njit_inline

__all__ = ["LADRC", "ladrc_step", "LADRC_STATES", "LADRC_CONSTANTS", "SPEC"]

# --8<-- [start:records]
#: The LADRC's internal states (its state record: the signals, these, ``fresh``).
LADRC_STATES: tuple[Field, ...] = (
    ("z", np.float64, (5,), "rad, rad/s, rad/s², rad/s³, rad/s⁴",
     "the ESO's prediction z⁻ of [q, q̇, q̈, q⃛, f] for the next step"),
)
#: The LADRC's constants.
LADRC_CONSTANTS: tuple[Field, ...] = (
    ("k1", np.float64, (), "1/s⁴", "state feedback gain on q, ω_c⁴"),
    ("k2", np.float64, (), "1/s³", "on q̇, 4 ω_c³"),
    ("k3", np.float64, (), "1/s²", "on q̈, 6 ω_c²"),
    ("k4", np.float64, (), "1/s", "on q⃛, 4 ω_c"),
    ("b0", np.float64, (), "1/(kg·m²·s²)", "the input gain K/(I J) of q⁽⁴⁾ = f + b0 u"),
    ("phi", np.float64, (25,), "", "the ESO's Φ (5×5, row-major), the zero-order hold of the chain"),
    ("gamma", np.float64, (5,), "", "its Γ, the input b0·u held over the period"),
    ("gain", np.float64, (5,), "", "its current-estimator gain L"),
    ("K", np.float64, (), "N·m/rad", "nominal joint stiffness (the motor-angle estimate of the signals)"),
    ("I", np.float64, (), "kg·m²", "nominal link inertia"),
    ("mgl", np.float64, (), "N·m", "nominal MgL"),
)
# --8<-- [end:records]


# --8<-- [start:ladrc_step]
@njit_inline
def ladrc_step(s, c, x, sin_x1, r, alpha1_residual, torque_residual, u_max, signals):
    """One control step from the measured link angle ``x[0]`` (the rest of ``x`` is not read) and
    the reference ``r = [y_d … y_d⁽⁴⁾]``; ``alpha1_residual`` is added to the link-speed reference
    ``ẏ_d`` (the virtual control α1 of the backstepping designs); the closed loops call it so.
    Returns the applied torque (N·m)."""
    z = s.z
    y = x[0]
    if s.fresh == 1:
        z[0], z[1], z[2], z[3], z[4] = y, 0.0, 0.0, 0.0, 0.0
    s.fresh = 0
    innovation = y - z[0]
    gain = c.gain
    for i in range(5):
        z[i] += gain[i] * innovation
    z1, z2, z3, z4, z5 = z[0], z[1], z[2], z[3], z[4]
    u_cmd = (c.k1 * (r[0] - z1) + c.k2 * (r[1] + alpha1_residual - z2) + c.k3 * (r[2] - z3) + c.k4 * (r[3] - z4)
             + r[4] - z5) / c.b0
    u = apply_torque(s, u_cmd, torque_residual, u_max)
    sig = s.sig
    sig.e1 = y - r[0]
    if signals:
        # the motor angle and speed the estimates imply through the nominal link equation,
        # I q̈ = K (θ − q) − MgL sin q (a residual policy's observation reads them on encoders)
        sig.x1_hat, sig.x2_hat = z1, z2
        sig.x3_hat = z1 + (c.I * z3 + c.mgl * math.sin(z1)) / c.K
        sig.x4_hat = z2 + (c.I * z4 + c.mgl * math.cos(z1) * z2) / c.K
    # the prediction over the period with the torque applied
    phi = c.phi
    b = c.b0 * u
    g = c.gamma
    for i in range(5):
        z[i] = (phi[5 * i] * z1 + phi[5 * i + 1] * z2 + phi[5 * i + 2] * z3 + phi[5 * i + 3] * z4
                + phi[5 * i + 4] * z5 + g[i] * b)
    return u
# --8<-- [end:ladrc_step]



# --8<-- [start:class]
class LADRC(ReferencePolicy):
    """Linear active disturbance rejection control on the link angle (module docstring).

    :param env: an FJM env (or a wrapper of one); its nominal parameters, ``dt`` and ``u_max``
        are used unless given.
    :type preset: str | None
    :param preset: a gain preset's name (:mod:`fjm_agents.controllers.presets`, e.g. ``"ladrc-tuned-2Nm"``):
        its gains replace the defaults below; gains given explicitly override the preset's.
    :param omega_c: the state feedback's bandwidth ω_c (rad/s): its four poles at −ω_c. Default
        20 rad/s, twice the link's own frequency √(K/I) of the paper's plant.
    :param omega_o: the observer's bandwidth ω_o (rad/s): its five poles at −ω_o; it must exceed
        ω_c. None (default): ten times the nominal joint's flexible mode ``√(K/I + K/J)`` (1005
        rad/s for the paper's plant), since the total disturbance the observer tracks holds the
        spring's oscillation at that frequency (Gao's 3–5 ω_c, far below it, leaves the paper's
        loop unstable).
    :param b0: the input gain of ``q⁽⁴⁾ = f + b0 u`` (1/(kg·m²·s²)); None (default): ``K/(I J)``
        of the nominal model.

    It reads only the link angle: ``measure="encoders"`` needs no ``observer=`` (it is one).
    """

    kind = "ladrc"
    reads_link_angle_only = True

    @accepts_preset
    def __init__(self, env=None, *, omega_c: float = 20.0, omega_o: float | None = None, b0: float | None = None,
                 **model) -> None:
        super().__init__(env, **model)
        p = self.nominal
        omega_o = 10.0 * math.sqrt(p.K / p.I + p.K / p.J) if omega_o is None else omega_o
        self._check_positive(omega_c=omega_c, omega_o=omega_o)
        if not omega_o > omega_c:
            raise ValueError(f"omega_o must exceed omega_c (the observer faster than the loop it serves), got "
                             f"omega_o={omega_o!r}, omega_c={omega_c!r}")
        if b0 is None:
            b0 = p.K / (p.I * p.J)
        self._check_positive(b0=b0)
        self.gains = dict(omega_c=omega_c, omega_o=omega_o, b0=b0)
        constants = SPEC.records.new_constants()
        c = constants[0]  # a view: writes go into the record
        c["k1"], c["k2"], c["k3"], c["k4"] = omega_c ** 4, 4.0 * omega_c ** 3, 6.0 * omega_c ** 2, 4.0 * omega_c
        c["b0"] = b0
        phi, gamma = chain_matrices(self.dt, order=5)
        c["phi"], c["gamma"] = phi.ravel(), gamma
        c["gain"] = eso_gain(self.dt, omega_o, order=5)
        c["K"], c["I"], c["mgl"] = p.K, p.I, p.M * p.g * p.L
        self.constants = constants
        self._check_sampling()
# --8<-- [end:class]


# --8<-- [start:spec]
#: The LADRC as the package knows it (:mod:`fjm_agents.controllers.registry`).
SPEC = ControllerSpec(
    name="ladrc", id=4, label="LADRC", step=ladrc_step, policy=LADRC, internal=LADRC_STATES,
    constants=LADRC_CONSTANTS, color="tab:purple",
    search_space={"omega_c": (2.0, 200.0), "omega_o": (10.0, 5000.0)})
# --8<-- [end:spec]
