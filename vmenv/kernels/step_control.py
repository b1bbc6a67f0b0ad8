"""Layer 1: the step-control policy of the adaptive integrators, written once.

Every adaptive loop (the compiled dopri5 of :mod:`vmenv.kernels.stepper`, its Python
reference and the Rosenbrock / BDF loops of :mod:`vmenv.dynamics.stiff`) takes its step-size
decisions from here, so the compiled and the Python loops take the same steps.  The functions
are ``@njit`` and callable from Python and from compiled code alike.

- accepted step: ``h_next = h * step_factor(err, err_prev, alpha, beta)``, the PI controller
  of Hairer & Wanner II, IV.2, ``SAFETY err^-alpha err_prev^beta`` clipped to
  ``[FAC_MIN, FAC_MAX]`` (``beta = 0``: the plain I controller);
- rejected step: ``h_next = h * reject_factor(err, order)``: ``SAFETY err^(-1/order)``, at
  least ``SHRINK_MIN``, or ``SHRINK_INVALID`` when the error is not what failed (an invalid
  mesh, a non-finite force);
- :func:`stalled`: an accepted step that no longer advances the time (the loops stop there,
  long before max_steps);
- :func:`underflow`: the step cannot get any shorter (``h < H_MIN_REL max(1, |t|)``) or the
  rejections swamp the accepted steps (``rejected > REJECT_SLACK + REJECT_PER_STEP steps``).
"""

from __future__ import annotations

import math

from numba import njit

SAFETY = 0.9
FAC_MIN = 0.2  # the most an accepted step may shrink the next one
FAC_MAX = 5.0  # the most it may grow it
ERR_FLOOR = 1e-10  # err below this counts as this (no infinite growth on a zero error)
ERR_PREV_FLOOR = 1e-4  # the PI memory: err_prev is at least this, and starts at it
SHRINK_MIN = 0.1  # the most a rejection on the error may shrink the step
SHRINK_INVALID = 0.25  # the shrink of a step rejected for anything but its error
H_MIN_REL = 1e-13  # underflow: the smallest step relative to max(1, |t|)
REJECT_SLACK = 100
REJECT_PER_STEP = 10

# dopri5: PI exponents for an error estimate of order 5 (Hairer & Wanner: 0.7/k, 0.4/k)
DOPRI5_ORDER = 5
DOPRI5_ALPHA = 0.7 / 5
DOPRI5_BETA = 0.4 / 5


@njit(cache=True)
def step_factor(err, err_prev, alpha, beta):
    """The factor from an accepted step of error norm ``err`` to the next step."""
    fac = SAFETY * max(err, ERR_FLOOR) ** (-alpha) * err_prev ** beta
    return min(FAC_MAX, max(FAC_MIN, fac))


@njit(cache=True)
def err_memory(err):
    """The ``err_prev`` the next PI step uses after an accepted step of error norm ``err``."""
    return max(err, ERR_PREV_FLOOR)


@njit(cache=True)
def reject_factor(err, order):
    """The factor a rejected step of error norm ``err`` shrinks by (``order``: of the error
    estimate); ``SHRINK_INVALID`` when the error was finite and within bounds (the step failed
    for another reason) or is not finite."""
    if not (math.isfinite(err) and err > 1.0):
        return SHRINK_INVALID
    return max(SHRINK_MIN, SAFETY * err ** (-1.0 / order))


STALL_AFTER = 100  # accepted steps before a too-short one counts as a stall (a first step may be tiny)


@njit(cache=True)
def too_short(h, t):
    """A step too short to advance the time in float64 (below H_MIN_REL of it)."""
    return h < H_MIN_REL * max(1.0, abs(t))


@njit(cache=True)
def stalled(h, t, steps):
    """An accepted step too short to advance the time, once the start is behind (the first
    steps of a tight-tolerance run may be that short and then grow, by up to FAC_MAX each):
    the run crawls (too stiff for the method, or a mesh barrier) and would spend max_steps
    without getting anywhere."""
    return steps > STALL_AFTER and too_short(h, t)


@njit(cache=True)
def underflow(h, t, steps, rejected):
    """The step cannot get any shorter, or rejections swamp the accepted steps."""
    return too_short(h, t) or rejected > REJECT_SLACK + REJECT_PER_STEP * steps
