"""Compiled inner loop of FJMResidual-v0: N control steps of base controller + plant."""

from __future__ import annotations

from agents.controller_kernels import controller_act
from fjm_gym._jit import njit
from agents.signals import SIG_ACTION
from fjm_gym.step_kernel import OUT_E1, env_step


@njit
def residual_control_steps(kind, s, c, u_max, x, k0, p, w2_in, dist_terms, dist_scale, ref_terms, bound, dt,
                           n_sub, noise, noise_std, n, alpha1_residual, torque_residual, out, meas):
    """Run ``n`` control steps from step ``k0`` with the residuals held.

    ``out`` holds the env's observation buffer at step ``k0`` (true state, reference, ...) and is
    advanced; ``meas`` receives the last measurement. Each step is exactly
    ``env.step(base.predict(obs))`` of FJM-v0 (same kernels, same noise row ``k``), with the
    residual entering the base controller. Returns ``(steps done, diverged, Σ e1², max |e1|)``
    over the true ``e1`` after each step.
    """
    sum_e2 = 0.0
    max_e = 0.0
    sum_u2 = 0.0
    for j in range(n):
        k = k0 + j
        for i in range(4):
            m = out[i] + noise[k, i] * noise_std[i]
            if m > bound[i]:
                m = bound[i]
            elif m < -bound[i]:
                m = -bound[i]
            meas[i] = m
        u = controller_act(kind, s, c, meas, out[4:9], alpha1_residual, torque_residual, u_max)
        if env_step(x, k * dt, u, s[SIG_ACTION], dt, n_sub, p, w2_in, dist_terms, dist_scale, ref_terms, bound, 0.0, out):
            return j, True, sum_e2, max_e, sum_u2
        sum_u2 += u * u
        e1 = out[OUT_E1]
        sum_e2 += e1 * e1
        if abs(e1) > max_e:
            max_e = abs(e1)
    return n, False, sum_e2, max_e, sum_u2
