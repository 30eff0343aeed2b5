"""RBCFC: the paper's proposed controller, eq. (38).

Two model-assisted RESOs (8)–(9) (:mod:`fjm_agents.blocks.reso`), three second-order command filters (4)
(:mod:`fjm_agents.blocks.command_filter`) and the error compensation system (16)
(:mod:`fjm_agents.blocks.compensation`), around the command-filtered backstepping laws

``α1 = −k1 e1 + ẏ_d``
``α2 = (−k2 e2 + K x1 + MgL sin x1 + I z1d − v1 − I d̂1) / K``
``α3 = −k3 e3 + z2d − K v2``
``u  = −k4 e4 − K (x1 − x3) + J z3d − v3 − J d̂2``

with ``e1 = x1 − y_d``, ``e_{i+1} = x_{i+1} − z_i``, ``v_i = e_i − ξ_i``, and the nominal
parameters of the env.

Our extension (not in the paper), off by default: ``alpha1_feedforward=τ`` adds ``τ·ÿ_d`` to α1,
``α1 = −k1 e1 + ẏ_d + τ ÿ_d``. The first command filter (4), ``H(s) = ω_n²/(s² + 2ζω_n s + ω_n²)
≈ 1 − (2ζ/ω_n) s`` at low frequency, delays α1 by its group delay ``2ζ/ω_n``, so without the term
``z1 ≈ ẏ_d(t − 2ζ/ω_n)`` and the link lags the reference; ``τ = 2ζ/ω_n`` (``"filter-delay"``)
cancels that lag to first order (the residual lag error is O(τ²) instead of O(τ)).
"""

from __future__ import annotations

import math

import numpy as np

from fjm_agents.blocks.command_filter import command_filter_matrices, command_filter_step
from fjm_agents.blocks.compensation import anti_windup_column, compensation_matrices, compensation_step
from fjm_agents.blocks.limited_command_filter import limited_command_filter_matrices, limited_command_filter_step
from fjm_agents.controllers.policy import ReferencePolicy
from fjm_agents.controllers.presets import accepts_preset
from fjm_agents.blocks.observers import (
    DEFAULT_BANDWIDTH, DEFAULT_INTENSITY, OBSERVERS, env_measurement_variance, fjm_observer_correct,
    fjm_observer_predict, observer_constants,
)
from fjm_agents.blocks.limited_command_filter import LCF_SIZE
from fjm_agents.blocks.observers import OBS_C_SIZE, OBS_STATE_SIZE
from fjm_agents.controllers.records import NOMINAL_FIELDS, Field
from fjm_agents.controllers.registry import ControllerSpec
from fjm_agents.blocks.reso import reso_decay, reso_estimate, reso_step
from fjm_agents.controllers.signals import apply_torque
from fjm_gym._jit import njit, njit_inline

__all__ = ["RBCFC", "rbcfc_act", "rbcfc_act_sin", "scf_output_step", "default_limits", "FILTER_STATES",
           "RBCFC_STATES", "RBCFC_CONSTANTS", "SPEC"]

#: The command filters' and the compensation system's states (the AFCFC has them too).
FILTER_STATES: tuple[Field, ...] = (
    ("z", np.float64, (6,), "rad/s, rad/s², rad, rad/s, rad/s, rad/s²",
     "the three command filters' states [z1, z1d, z2, z2d, z3, z3d]"),
    ("xi", np.float64, (4,), "rad, rad/s, rad, rad/s", "the compensation system's [ξ1, ξ2, ξ3, ξ4]"),
)
#: The RBCFC's internal states (its state record: the signals, these, ``fresh``).
RBCFC_STATES: tuple[Field, ...] = (
    ("p1", np.float64, (), "rad/s²", "RESO (8)'s auxiliary state p1 (d̂1 = p1 + β1 q̇)"),
    ("p2", np.float64, (), "rad/s²", "RESO (9)'s auxiliary state p2 (d̂2 = p2 + β2 θ̇)"),
    *FILTER_STATES,
    ("obs", np.float64, (OBS_STATE_SIZE,), "rad, rad/s, rad/s², rad, rad/s, rad/s²",
     "the output-feedback observer's [q̂, q̂̇, d̂1, θ̂, θ̂̇, d̂2] (fjm_agents.blocks.observers)"),
)
#: The RBCFC's constants (:class:`fjm_agents.controllers.rbcfc.RBCFC`), ``(name, dtype, shape, unit, meaning)``.
RBCFC_CONSTANTS: tuple[Field, ...] = (
    ("k1", np.float64, (), "1/s", "backstepping gain k1"),
    ("k2", np.float64, (), "N·m·s/rad", "k2"),
    ("k3", np.float64, (), "1/s", "k3"),
    ("k4", np.float64, (), "N·m·s/rad", "k4"),
    ("beta1", np.float64, (), "1/s", "RESO (8) gain β1"),
    ("beta2", np.float64, (), "1/s", "RESO (9) gain β2"),
    *NOMINAL_FIELDS,
    ("reso_decay1", np.float64, (), "1", "e^{−β1 dt}, RESO (8)'s decay over a period"),
    ("reso_decay2", np.float64, (), "1", "e^{−β2 dt}"),
    ("lemma1", np.int64, (), "", "1: the filters start at z_i(0) = α_i(0) (scf_init='lemma1'); 0: at zero"),
    ("scf", np.float64, (6,), "", "the command filters' ZOH matrices (fjm_agents.blocks.command_filter)"),
    ("comp", np.float64, (28,), "", "the compensation system's ZOH matrices Φ (4×4), Γ (4×3) (fjm_agents.blocks.compensation)"),
    ("mgl", np.float64, (), "N·m", "MgL of the nominal model"),
    ("k_over_i", np.float64, (), "1/s²", "K/I"),
    ("mgl_over_i", np.float64, (), "1/s²", "MgL/I"),
    ("k_over_j", np.float64, (), "1/s²", "K/J"),
    ("alpha1_ff_tau", np.float64, (), "s", "τ of the α1 feed-forward τ·ÿ_d (0: the paper's law)"),
    ("observer", np.int64, (), "", "1: output feedback through fjm_agents.blocks.observers; 0: the paper's RESOs"),
    ("obs", np.float64, (OBS_C_SIZE,), "", "the observers' constants (fjm_agents.blocks.observers.fjm_observer_constants)"),
    ("aware", np.int64, (), "", "1: saturation-aware (limited filters, anti-windup); 0: the paper's filters"),
    ("lcf", np.float64, (LCF_SIZE,), "",
     "the limited command filters' matrices (fjm_agents.blocks.limited_command_filter)"),
    ("link_speed_limit", np.float64, (), "rad/s", "filter 1's magnitude limit (inf: none)"),
    ("link_accel_limit", np.float64, (), "rad/s²", "filter 1's rate limit"),
    ("deflection_limit", np.float64, (), "rad", "filter 2's window q ± deflection_limit"),
    ("motor_speed_limit", np.float64, (), "rad/s", "filter 2's rate and filter 3's magnitude limit (inf: none)"),
    ("motor_accel_limit", np.float64, (), "rad/s²", "filter 3's rate limit"),
    ("anti_windup", np.float64, (4,), "1/(N·m)·(rad, rad/s, rad, rad/s)",
     "the anti-windup input column of (16), divided by J (fjm_agents.blocks.compensation.anti_windup_column)"),
)

SATURATIONS = (None, "aware")
#: The limits of ``saturation="aware"`` (units and defaults: :func:`default_limits`).
LIMIT_NAMES = ("link_speed_limit", "link_accel_limit", "deflection_limit", "motor_speed_limit", "motor_accel_limit")


def default_limits(u_max: float, nominal, link_accel_limit: float | None = None) -> dict[str, float]:
    """The command-filter limits of the saturation-aware RBCFC, derived from the torque limit and
    the nominal plant (what the motor can sustain, not numbers tuned to a case):

    - ``link_accel_limit = (u_max − MgL)/I`` (rad/s²): the link acceleration the spring can give
      against the largest gravity torque when it passes on the whole motor torque;
    - ``deflection_limit = u_max/K`` (rad): the link–motor deflection whose spring torque the motor
      can hold (filter 2 keeps the motor-angle command within ``q ± u_max/K``);
    - ``motor_accel_limit = u_max/J`` (rad/s²): the motor acceleration of the whole torque;
    - ``link_speed_limit``, ``motor_speed_limit`` (rad/s): ``inf`` (the plant has no speed limit;
      a real motor's rated speed goes here).

    :param u_max: the torque limit (N·m); must exceed MgL unless ``link_accel_limit`` is given.
    :param nominal: the controller's nominal :class:`fjm_gym.params.FJMParams`.
    :param link_accel_limit: used as given instead of derived.
    """
    mgl = nominal.M * nominal.g * nominal.L
    if link_accel_limit is None and not u_max > mgl:
        raise ValueError(f"saturation='aware' needs u_max > MgL = {mgl:.4g} N·m (the torque that holds the link "
                         f"against gravity), got u_max={u_max!r}; or give link_accel_limit explicitly")
    return {"link_speed_limit": math.inf,
            "link_accel_limit": (u_max - mgl) / nominal.I if link_accel_limit is None else float(link_accel_limit),
            "deflection_limit": u_max / nominal.K, "motor_speed_limit": math.inf,
            "motor_accel_limit": u_max / nominal.J}

SCF_INITS = ("zero", "lemma1")
#: The named value of ``alpha1_feedforward``: τ = 2ζ/ω_n, the first command filter's group delay.
FILTER_DELAY = "filter-delay"


def alpha1_feedforward_tau(alpha1_feedforward: float | str | None, omega_n: float, zeta: float) -> float:
    """τ (s) of the α1 feed-forward ``τ·ÿ_d`` for an ``alpha1_feedforward`` argument: 0 for None,
    ``2ζ/ω_n`` for ``"filter-delay"``, else the number itself (finite, ≥ 0)."""
    if alpha1_feedforward is None:
        return 0.0
    if isinstance(alpha1_feedforward, str):
        if alpha1_feedforward == FILTER_DELAY:
            return 2.0 * zeta / omega_n
    elif isinstance(alpha1_feedforward, (int, float, np.integer, np.floating)) and not isinstance(alpha1_feedforward, bool):
        tau = float(alpha1_feedforward)
        if math.isfinite(tau) and tau >= 0.0:
            return tau
    raise ValueError(f"alpha1_feedforward must be None, {FILTER_DELAY!r} or a finite number of seconds ≥ 0, "
                     f"got {alpha1_feedforward!r}")


@njit_inline
def scf_output_step(z, fresh, init_lemma1, i, alpha):
    """Filter ``i``'s outputs ``(z_i, z_id)`` from the filter states ``z`` (6,); start it at α if Lemma 1."""
    j = 2 * i
    if fresh and init_lemma1:
        z[j] = alpha
        z[j + 1] = 0.0
    return z[j], z[j + 1]


@njit_inline
def advance_filters_and_compensation(s, scf, comp, a1, a2, a3):
    """Advance the three command filters and the compensation system of state ``s`` over one
    period (``scf``, ``comp``: their ZOH matrices)."""
    z = s.z
    z1, z1d = command_filter_step(z[0], z[1], a1, scf)
    z2, z2d = command_filter_step(z[2], z[3], a2, scf)
    z3, z3d = command_filter_step(z[4], z[5], a3, scf)
    compensation_step(s.xi, z[0] - a1, z[2] - a2, z[4] - a3, comp)
    z[0], z[1], z[2], z[3], z[4], z[5] = z1, z1d, z2, z2d, z3, z3d


@njit_inline
def advance_limited_filters_and_compensation(s, k, q, torque_residual, a1, a2, a3):
    """The saturation-aware counterpart of :func:`advance_filters_and_compensation` (``k`` the
    RBCFC's constants record): the command filters with magnitude and rate limits
    (:mod:`fjm_agents.blocks.limited_command_filter`; filter 2's window is ``q ± deflection_limit``), the
    compensation system (16) driven by the filtered minus unfiltered virtual controls ``z_i − α_i``
    (``a1, a2, a3``: the α_i of this step) and, on ``ξ̇4``, the anti-windup term ``(u − u_c)/J`` of
    the applied minus the commanded torque (read from the signals, which :func:`apply_torque`
    always writes)."""
    m = k.lcf
    sig = s.sig
    z = s.z
    speed = k.link_speed_limit
    deflection = k.deflection_limit
    motor_speed = k.motor_speed_limit
    z1, z1d = limited_command_filter_step(z[0], z[1], a1, -speed, speed, k.link_accel_limit, m)
    z2, z2d = limited_command_filter_step(z[2], z[3], a2, q - deflection, q + deflection, motor_speed, m)
    z3, z3d = limited_command_filter_step(z[4], z[5], a3, -motor_speed, motor_speed, k.motor_accel_limit, m)
    xi = s.xi
    compensation_step(xi, z[0] - a1, z[2] - a2, z[4] - a3, k.comp)
    w = sig.torque - (sig.torque_command + torque_residual)
    aw = k.anti_windup
    for i in range(4):
        xi[i] += aw[i] * w
    z[0], z[1], z[2], z[3], z[4], z[5] = z1, z1d, z2, z2d, z3, z3d


@njit_inline
def advance(s, k, q, torque_residual, a1, a2, a3):
    """Advance the filters and the compensation over the period with this step's virtual
    controls ``a1, a2, a3``: the paper's or the saturation-aware ones (``k`` the RBCFC's
    constants record)."""
    if k.aware:
        advance_limited_filters_and_compensation(s, k, q, torque_residual, a1, a2, a3)
    else:
        advance_filters_and_compensation(s, k.scf, k.comp, a1, a2, a3)


@njit
def rbcfc_act(s, c, x, r, alpha1_residual, torque_residual, u_max):
    """One control step of eq. (38): compute the torque from measurement ``x`` and reference
    ``r = [y_d, ẏ_d, …]``, then advance the observers, filters and compensation over the period
    with ``x`` and the applied torque held. ``s`` is the controller's state record
    (:data:`RBCFC_STATES`), ``c`` its constants record (:data:`RBCFC_CONSTANTS`). Returns the
    applied torque (N·m)."""
    return rbcfc_act_sin(s, c, x, math.sin(x[0]), r, alpha1_residual, torque_residual, u_max, True)


@njit_inline
def rbcfc_act_sin(s, c, x, sin_x1, r, alpha1_residual, torque_residual, u_max, signals):
    """:func:`rbcfc_act` with ``sin x[0]`` given: a noise-free closed loop shares it with the
    plant's first RK4 stage, which needs the same value.

    :param signals: whether to write the plotted signals (d̂_i, α_i, z_i, z_id, e_i, v_i, ξ_i,
        the observer's estimates) into ``s.sig``; the action and the torques are written always.
        False only where nobody reads them: the episode runner's steps that it does not record
        (writing them is about 5 % of a step's instructions).
    """
    k = c
    fresh = s.fresh == 1
    s.fresh = 0
    if k.observer:
        return _rbcfc_output_feedback(s, k, x, fresh, r, alpha1_residual, torque_residual, u_max, signals)
    d1h = reso_estimate(s.p1, k.beta1, x[1])
    d2h = reso_estimate(s.p2, k.beta2, x[3])
    u, a1, a2, a3 = rbcfc_laws(s, k, x[0], x[1], x[2], x[3], sin_x1, d1h, d2h, fresh, r, alpha1_residual,
                               torque_residual, u_max, signals)
    # Model-assisted RESOs (8)-(9): known parts x3 + g1(x) and u/J + g2(x), nominal model.
    g1 = -x[2] - k.k_over_i * (x[0] - x[2]) - k.mgl_over_i * sin_x1
    g2 = k.k_over_j * (x[0] - x[2])
    s.p1 = reso_step(s.p1, k.beta1, k.reso_decay1, x[1], x[2] + g1)
    s.p2 = reso_step(s.p2, k.beta2, k.reso_decay2, x[3], u / k.J + g2)
    advance(s, k, x[0], torque_residual, a1, a2, a3)
    return u


@njit_inline
def _rbcfc_output_feedback(s, k, y, fresh, r, alpha1_residual, torque_residual, u_max, signals):
    """:func:`rbcfc_act_sin` with an observer: correct it with the encoder angles ``y[0]``, ``y[2]``
    (``y[1]``, ``y[3]`` are not read), run the laws (38) on its estimates, then predict it over
    the period with the applied torque (reading note 16)."""
    z = s.obs
    oc = k.obs
    fjm_observer_correct(z, oc, fresh, y[0], y[2])
    q_hat = z[0]
    if signals:
        sig = s.sig
        sig.x1_hat, sig.x2_hat, sig.x3_hat, sig.x4_hat = q_hat, z[1], z[3], z[4]
    u, a1, a2, a3 = rbcfc_laws(s, k, q_hat, z[1], z[3], z[4], math.sin(q_hat), z[2], z[5], fresh, r, alpha1_residual,
                               torque_residual, u_max, signals)
    fjm_observer_predict(z, oc, u, y[0], y[2])
    advance(s, k, q_hat, torque_residual, a1, a2, a3)
    return u


@njit_inline
def rbcfc_laws(s, k, x1, x2, x3, x4, sin_x1, d1h, d2h, fresh, r, alpha1_residual, torque_residual, u_max, signals):
    """The laws (38) from the state ``[x1, x2, x3, x4]`` (measured or estimated) and the
    disturbance estimates (``k`` the RBCFC's constants record); applies the torque and, with
    ``signals``, records the signals. Returns the applied torque (N·m) and the virtual controls
    ``α1, α2, α3`` that drive the filters and the compensation."""
    lemma1 = k.lemma1 == 1
    K, I, J = k.K, k.I, k.J
    mgl = k.mgl
    xi = s.xi
    xi1, xi2, xi3, xi4 = xi[0], xi[1], xi[2], xi[3]
    z = s.z

    e1 = x1 - r[0]
    v1 = e1 - xi1
    # k.alpha1_ff_tau = 0 (the paper's law) adds exactly ±0.0: the same α1 bit for bit.
    a1 = -k.k1 * e1 + r[1] + alpha1_residual + k.alpha1_ff_tau * r[2]
    z1, z1d = scf_output_step(z, fresh, lemma1, 0, a1)
    e2 = x2 - z1
    v2 = e2 - xi2
    a2 = (-k.k2 * e2 + K * x1 + mgl * sin_x1 + I * z1d - v1 - I * d1h) / K
    z2, z2d = scf_output_step(z, fresh, lemma1, 1, a2)
    e3 = x3 - z2
    v3 = e3 - xi3
    a3 = -k.k3 * e3 + z2d - K * v2
    z3, z3d = scf_output_step(z, fresh, lemma1, 2, a3)
    e4 = x4 - z3
    v4 = e4 - xi4
    u_cmd = -k.k4 * e4 - K * (x1 - x3) + J * z3d - v3 - J * d2h
    u = apply_torque(s, u_cmd, torque_residual, u_max)

    if signals:
        sig = s.sig
        sig.d1_hat, sig.d2_hat = d1h, d2h
        sig.alpha1, sig.alpha2, sig.alpha3 = a1, a2, a3
        sig.z1, sig.z1d, sig.z2, sig.z2d, sig.z3, sig.z3d = z1, z1d, z2, z2d, z3, z3d
        sig.e1, sig.e2, sig.e3, sig.e4 = e1, e2, e3, e4
        sig.v1, sig.v2, sig.v3, sig.v4 = v1, v2, v3, v4
        sig.xi1, sig.xi2, sig.xi3, sig.xi4 = xi1, xi2, xi3, xi4
    return u, a1, a2, a3



class RBCFC(ReferencePolicy):
    """The proposed RESO-based command-filtered backstepping controller, eq. (38).

    :param env: an FJM env (or a wrapper of one); its nominal parameters, ``dt`` and ``u_max``
        are used unless given.
    :type preset: str | None
    :param preset: a gain preset's name (:mod:`fjm_agents.controllers.presets`, e.g. ``"tuned-2Nm"``): its gains
        replace the defaults below; gains given explicitly override the preset's.
    :param k1: backstepping gain (Section 5: 7).
    :param k2: backstepping gain (25).
    :param k3: backstepping gain (8).
    :param k4: backstepping gain (8).
    :param omega_n: command-filter bandwidth ω_n (1100 rad/s).
    :param zeta: command-filter damping ζ (0.8).
    :param beta1: RESO (8) gain β1 (50 1/s).
    :param beta2: RESO (9) gain β2 (50 1/s).
    :param scf_init: ``"zero"`` (Section 5: filters and compensation start at 0, default) or
        ``"lemma1"`` (``z_i(0) = α_i(0)``, ``z_id(0) = 0``), reading note 7.
    :param xi4_rate: ``"printed"`` (``ξ̇4 = −k4 ξ4`` as in (16)) or ``"lyapunov"``
        (``−(k4/J) ξ4``, as (35) implies; reading note 5); None (default): ``"printed"``, or
        ``"lyapunov"`` with ``saturation="aware"``.
    :param alpha1_feedforward: our extension, not in the paper: ``α1 = −k1 e1 + ẏ_d + τ ÿ_d``,
        compensating the first command filter's lag (module docstring). None (default) or 0: the
        paper's law, bit for bit; a number: τ in seconds (finite, ≥ 0); ``"filter-delay"``:
        ``τ = 2ζ/ω_n`` of this controller's own filter (1.4545e-3 s with the paper's ω_n, ζ).
        The τ used is the attribute ``alpha1_feedforward_tau``.
    :param observer: output feedback (a real joint measures only the two angles): None
        (default: the paper's RESOs (8)–(9) on the measured full state), ``"eso"`` (a discrete
        extended state observer per subsystem, bandwidth ``observer_bandwidth``) or ``"kalman"``
        (a steady-state Kalman filter per subsystem, :mod:`fjm_agents.blocks.observers`). With an
        observer the laws (38) use its estimates ``q̂, q̂̇, θ̂, θ̂̇, d̂1, d̂2`` and only the measured
        angles are read; the observer is fed the applied torque. Required when the env has
        ``measure="encoders"``.
    :param observer_bandwidth: ESO bandwidth ω_o (rad/s): a number or (link, motor); default
        :data:`fjm_agents.blocks.observers.DEFAULT_BANDWIDTH`.
    :param observer_intensity: Kalman random-walk intensity of d1, d2 ((rad/s²)²/s): a number or
        (link, motor); default :data:`fjm_agents.blocks.observers.DEFAULT_INTENSITY`.
    :param measurement_variance: Kalman ``R`` (rad²): a number or (link, motor); None (default):
        from the env, ``Δ²/12 + σ²`` of each encoder (:func:`fjm_gym.sensors.measurement_variance`).
    :param observer_input: the angles in the observers' model input, ``"estimated"`` (default) or
        ``"measured"`` (:mod:`fjm_agents.blocks.observers`).
    :param saturation: None (default: the paper's RBCFC, bit for bit) or ``"aware"``, our
        extension for a torque-limited motor (``u_max``), after command-filtered backstepping
        (Farrell, Polycarpou, Sharma, Dong, IEEE TAC 2009): the command filters (4) get magnitude
        and rate limits (:mod:`fjm_agents.blocks.limited_command_filter`), the compensation system (16) is
        driven by the filtered minus unfiltered virtual controls ``z_i − α_i`` (as in the paper) and
        ``ξ̇4`` by the anti-windup term ``(u − u_c)/J`` of the applied minus the commanded torque, so
        the compensated errors ``v_i`` do not wind up while the torque or a filter saturates. The
        observer is fed the applied torque in both modes. ``xi4_rate`` then defaults to
        ``"lyapunov"`` (``ξ̇4 = −(k4/J)ξ4 + (u − u_c)/J`` makes ``J v̇4 = −k4 v4 − v3`` whatever
        the saturation; with the printed ``−k4 ξ4`` the term does not cancel and the loop stalls).
    :param link_speed_limit: filter 1's magnitude limit (rad/s); None: :func:`default_limits`.
    :param link_accel_limit: filter 1's rate limit (rad/s²); None: ``(u_max − MgL)/I``.
    :param deflection_limit: filter 2's window ``q ± deflection_limit`` (rad); None: ``u_max/K``.
    :param motor_speed_limit: filter 2's rate and filter 3's magnitude limit (rad/s); None: none.
    :param motor_accel_limit: filter 3's rate limit (rad/s²); None: ``u_max/J``.
        The limits in use are the attribute ``limits`` (a dict; None without ``saturation``).
    """

    kind = "rbcfc"
    observers = OBSERVERS

    @accepts_preset
    def __init__(self, env=None, *, k1: float = 7.0, k2: float = 25.0, k3: float = 8.0, k4: float = 8.0,
                 omega_n: float = 1100.0, zeta: float = 0.8, beta1: float = 50.0, beta2: float = 50.0,
                 scf_init: str = "zero", xi4_rate: str | None = None,
                 alpha1_feedforward: float | str | None = None, observer: str | None = None,
                 observer_bandwidth: float | tuple = DEFAULT_BANDWIDTH,
                 observer_intensity: float | tuple = DEFAULT_INTENSITY,
                 measurement_variance: float | tuple | None = None, observer_input: str = "estimated",
                 saturation: str | None = None, link_speed_limit: float | None = None,
                 link_accel_limit: float | None = None, deflection_limit: float | None = None,
                 motor_speed_limit: float | None = None, motor_accel_limit: float | None = None,
                 **model) -> None:
        super().__init__(env, observer=observer, **model)
        self._check_positive(k1=k1, k2=k2, k3=k3, k4=k4, omega_n=omega_n, zeta=zeta, beta1=beta1, beta2=beta2)
        if scf_init not in SCF_INITS:
            raise ValueError(f"scf_init must be one of {SCF_INITS}, got {scf_init!r}")
        if saturation not in SATURATIONS:
            raise ValueError(f"saturation must be one of {SATURATIONS}, got {saturation!r}")
        if xi4_rate is None:
            xi4_rate = "lyapunov" if saturation == "aware" else "printed"
        if xi4_rate not in ("printed", "lyapunov"):
            raise ValueError(f"xi4_rate must be 'printed' or 'lyapunov', got {xi4_rate!r}")
        given = {"link_speed_limit": link_speed_limit, "link_accel_limit": link_accel_limit,
                 "deflection_limit": deflection_limit, "motor_speed_limit": motor_speed_limit,
                 "motor_accel_limit": motor_accel_limit}
        if saturation is None and any(v is not None for v in given.values()):
            raise ValueError(f"{[k for k, v in given.items() if v is not None]} need saturation='aware'")
        for name, v in given.items():
            if v is not None and not (isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool)
                                      and v > 0):
                raise ValueError(f"{name} must be None (derived from u_max) or a number > 0 (inf: none), got {v!r}")
        self.alpha1_feedforward_tau = alpha1_feedforward_tau(alpha1_feedforward, omega_n, zeta)
        self.gains = dict(k1=k1, k2=k2, k3=k3, k4=k4, omega_n=omega_n, zeta=zeta, beta1=beta1, beta2=beta2,
                          scf_init=scf_init, xi4_rate=xi4_rate, alpha1_feedforward=alpha1_feedforward)
        p = self.nominal
        constants = SPEC.records.new_constants()
        c = constants[0]  # a view: writes go into the record
        c["k1"], c["k2"], c["k3"], c["k4"] = k1, k2, k3, k4
        c["beta1"], c["beta2"] = beta1, beta2
        c["M"], c["g"], c["L"], c["K"], c["I"], c["J"] = p.as_array()
        mgl = p.M * p.g * p.L
        c["mgl"], c["k_over_i"], c["mgl_over_i"], c["k_over_j"] = mgl, p.K / p.I, mgl / p.I, p.K / p.J
        c["reso_decay1"], c["reso_decay2"] = reso_decay(beta1, self.dt), reso_decay(beta2, self.dt)
        c["lemma1"] = 1 if scf_init == "lemma1" else 0
        c["scf"] = command_filter_matrices(omega_n, zeta, self.dt)
        c4 = k4 / p.J if xi4_rate == "lyapunov" else k4
        c["comp"] = compensation_matrices((k1, k2 / p.I, k3, c4), p.K / p.I, self.dt)
        c["alpha1_ff_tau"] = self.alpha1_feedforward_tau
        if observer is not None:
            if measurement_variance is None and observer == "kalman":
                measurement_variance = env_measurement_variance(env)
            c["observer"] = 1
            c["obs"] = observer_constants(
                observer, p, self.dt, bandwidth=observer_bandwidth, intensity=observer_intensity,
                measurement_variance=measurement_variance, model_input=observer_input)
            # only the options that matter, so that a copy (sampling.py's _rebuild) is the same controller
            self.gains["observer"] = observer
            self.gains["observer_input"] = observer_input
            if observer == "eso":
                self.gains["observer_bandwidth"] = observer_bandwidth
            else:
                self.gains["observer_intensity"] = observer_intensity
                self.gains["measurement_variance"] = measurement_variance
        self.limits = None
        if saturation == "aware":
            derived = default_limits(self.u_max, p, link_accel_limit)
            self.limits = {k: float(v) if v is not None else derived[k] for k, v in given.items()}
            c["aware"] = 1
            c["lcf"] = limited_command_filter_matrices(omega_n, zeta, self.dt)
            for name in LIMIT_NAMES:
                c[name] = self.limits[name]
            c["anti_windup"] = anti_windup_column((k1, k2 / p.I, k3, c4), p.K / p.I, self.dt) / p.J
            self.gains.update(saturation=saturation, **self.limits)
        self.constants = constants
        self._check_sampling()


#: The RBCFC as the package knows it (:mod:`fjm_agents.controllers.registry`).
SPEC = ControllerSpec(
    name="rbcfc", id=0, label="RBCFC (proposed)", step=rbcfc_act_sin, policy=RBCFC, internal=RBCFC_STATES,
    constants=RBCFC_CONSTANTS, measured_sin=True, k1_law=True, paper=True,
    color="tab:red",
    # fjm-tune: ranges containing the Section 5 gains; omega_n·dt <= 0.5 at 10 kHz; the filters' start
    # is a choice because the zero start's filter-derivative kick dominates the start-up torque peak
    search_space={"k1": (1.0, 100.0), "k2": (2.5, 500.0), "k3": (0.8, 200.0), "k4": (0.8, 200.0),
                  "omega_n": (300.0, 5000.0), "zeta": (0.4, 1.5), "beta1": (5.0, 2000.0), "beta2": (5.0, 2000.0),
                  "scf_init": ["zero", "lemma1"]})
