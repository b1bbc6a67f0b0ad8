"""Likelihoods and the posterior.

* :class:`GaussianLikelihood`: i.i.d. Gaussian position noise on every observed vertex
  coordinate of every frame.
* :class:`SyntheticLikelihood` (Wood 2010): the summaries of ``n_rep`` noisy replicates of
  the simulated trajectory give a Gaussian (mean, covariance) evaluated at the observed
  summaries.  The simulator is deterministic up to the observation noise, so one ODE solve
  per parameter suffices and the replicates only redraw the noise.  With common random
  numbers (``crn=True``, default) the same noise draws are used at every parameter, which
  makes the synthetic log-likelihood a smooth, reproducible function (needed for exact
  resumes); :func:`choose_n_rep` picks ``n_rep`` so that its noise across independent draws
  has standard deviation about 1 or below.
* :class:`Posterior`: prior + likelihood in a parameterisation, picklable for pools.  A
  failed forward run (:class:`vmenv.SimulationError`) is a -inf log-likelihood, counted and
  warned about, never a silent NaN.  Samplers that collect the failure flag of every
  evaluation (:func:`calibration.mcmc.run_ensembles`) use :meth:`Posterior.silenced` and
  report the total once per run instead of one warning per failure.
"""

from __future__ import annotations

import copy
import math
import warnings

import numpy as np

import vmenv
from vmenv.errors import InputError

from .forward import RelaxationModel, add_noise, invariant_summaries

__all__ = ["GaussianLikelihood", "SyntheticLikelihood", "Posterior", "ForwardModelWarning", "choose_n_rep"]


class ForwardModelWarning(RuntimeWarning):
    """A forward run failed; its log-likelihood was set to -inf."""


class GaussianLikelihood:
    """``log p(data | K_A, A0)`` with i.i.d. ``N(0, sigma^2)`` noise on vertex positions.

    Parameters
    ----------
    model : RelaxationModel
    frames : (n_obs, Nv, 2) observed positions
    sigma : float
        Noise standard deviation (may differ from the data set's, e.g. in tests of a
        misspecified model).
    """

    def __init__(self, model: RelaxationModel, frames, sigma):
        frames = np.asarray(frames, dtype=float)
        if frames.shape != model.shape:
            raise InputError(f"data frames have shape {frames.shape}; the forward model gives {model.shape}")
        if not np.all(np.isfinite(frames)):
            raise InputError("data frames contain NaN or inf")
        if not (math.isfinite(sigma) and sigma > 0):
            raise InputError(f"sigma must be finite and > 0, got {sigma}")
        self.model = model
        self.frames = frames
        self.sigma = float(sigma)
        self._norm = -frames.size * math.log(self.sigma * math.sqrt(2 * math.pi))

    @classmethod
    def from_dataset(cls, ds, *, rtol=1e-5):
        return cls(RelaxationModel(ds.tissue0, ds.times, rtol=rtol), ds.frames, ds.sigma)

    def pointwise(self, x):
        """Log-likelihood of each observed coordinate ``(n_obs, Nv, 2)`` for a simulated
        trajectory ``x`` (they sum to :meth:`from_prediction`): the ``log_likelihood``
        group of a DataTree, for PSIS-LOO."""
        r = (np.asarray(x, dtype=float) - self.frames) / self.sigma
        return -0.5 * r * r - math.log(self.sigma * math.sqrt(2 * math.pi))

    def from_prediction(self, x):
        """Log-likelihood of a simulated trajectory ``x`` (no forward run)."""
        r = (x - self.frames) / self.sigma
        return self._norm - 0.5 * float(np.sum(r * r))

    def __call__(self, K_A, A0):
        return self.from_prediction(self.model.run(K_A, A0))


class SyntheticLikelihood:
    """Wood's (2010) synthetic likelihood on gauge-invariant summaries.

    Parameters
    ----------
    model : RelaxationModel
    frames : observed positions ``(n_obs, Nv, 2)``
    sigma : observation noise of the replicates
    groups : cell -> group map for the summaries
    n_rep : number of noisy replicates per evaluation
    seed : seed of the replicate noise
    crn : reuse the same noise draws at every evaluation (common random numbers)
    """

    def __init__(self, model: RelaxationModel, frames, sigma, groups, *, n_rep=50, seed=0, crn=True):
        frames = np.asarray(frames, dtype=float)
        if frames.shape != model.shape:
            raise InputError(f"data frames have shape {frames.shape}; the forward model gives {model.shape}")
        if not np.all(np.isfinite(frames)):
            raise InputError("data frames contain NaN or inf")
        self.model = model
        self.sigma = float(sigma)
        self.groups = np.asarray(groups)
        self.observed = invariant_summaries(model.tissue0, frames, self.groups)
        if int(n_rep) < self.observed.size + 3:
            raise InputError(f"n_rep={n_rep} is too small for {self.observed.size} summaries; "
                             f"need at least {self.observed.size + 3} for a covariance estimate")
        self.n_rep = int(n_rep)
        self.seed = seed
        self.crn = bool(crn)
        self._calls = 0

    def _noise_rng(self):
        if self.crn:
            return np.random.default_rng(self.seed)
        self._calls += 1
        return np.random.default_rng(np.random.SeedSequence([int(self.seed), self._calls]))

    def from_prediction(self, x, rng=None):
        rng = self._noise_rng() if rng is None else rng
        reps = add_noise(np.broadcast_to(x, (self.n_rep,) + x.shape), self.sigma, rng)
        s = invariant_summaries(self.model.tissue0, reps, self.groups)
        mu = s.mean(axis=0)
        cov = np.cov(s, rowvar=False)
        # a tiny ridge keeps the covariance positive definite when a summary barely varies
        cov += 1e-12 * np.trace(cov) / cov.shape[0] * np.eye(cov.shape[0])
        sign, logdet = np.linalg.slogdet(cov)
        if sign <= 0:
            raise vmenv.SimulationError("synthetic likelihood covariance is singular")
        d = self.observed - mu
        return -0.5 * (float(d @ np.linalg.solve(cov, d)) + logdet + d.size * math.log(2 * math.pi))

    def __call__(self, K_A, A0):
        return self.from_prediction(self.model.run(K_A, A0))


def choose_n_rep(synlik: SyntheticLikelihood, K_A, A0, *, target_sd=1.0, n_trials=12, start=None,
                 max_rep=4000, seed=0):
    """Smallest ``n_rep`` (doubling from ``start``) whose synthetic log-likelihood at
    ``(K_A, A0)`` has a standard deviation over ``n_trials`` independent noise draws at most
    ``target_sd``.  Returns ``(n_rep, sd, table)`` with ``table`` the (n_rep, sd) pairs tried.
    Sets ``synlik.n_rep`` to the choice."""
    x = synlik.model.run(K_A, A0)
    n = max(int(start or 2 * (synlik.observed.size + 3)), synlik.observed.size + 3)
    table = []
    while True:
        synlik.n_rep = n
        vals = [synlik.from_prediction(x, np.random.default_rng(np.random.SeedSequence([int(seed), n, k])))
                for k in range(n_trials)]
        sd = float(np.std(vals, ddof=1))
        table.append((n, sd))
        if sd <= target_sd or 2 * n > max_rep:
            return n, sd, table
        n *= 2


class Posterior:
    """Log posterior ``log p(theta) + log L(theta)`` in a parameterisation.

    ``posterior.log_prob(theta)`` returns a float; calling the object returns
    ``(log_prob, failed)``: emcee passes ``failed`` on as a blob, and
    :func:`calibration.mcmc.run_ensembles` counts the flags of every evaluation as the
    results come back to the calling process (this survives process pools, where a counter
    in the worker would be lost).

    Each failure warns (:class:`ForwardModelWarning`) unless ``warn=False``; ``n_failed``
    and ``n_calls`` count the evaluations made in this process only (a pool's workers
    count their own copies), so totals over a parallel run come from the returned flags.
    """

    def __init__(self, param, prior, loglike, *, warn=True):
        if prior.param is not param:
            raise InputError("the prior was built for a different parameterisation object")
        model = getattr(loglike, "model", None)
        if model is not None and hasattr(model, "tissue0"):
            param.check_tissue(model.tissue0, f"Posterior in {type(param).__name__} coordinates")
        self.param = param
        self.prior = prior
        self.loglike = loglike
        self.warn = bool(warn)
        self.n_failed = 0
        self.n_calls = 0

    def silenced(self):
        """A copy (same parameterisation, prior and likelihood; its own counters) that does
        not warn per failure: for callers that count the returned failure flags and report
        them themselves."""
        p = copy.copy(self)
        p.warn = False
        p.n_failed = 0
        p.n_calls = 0
        return p

    @property
    def ndim(self):
        return self.param.ndim

    def _evaluate(self, theta):
        self.n_calls += 1
        # outside the parameterisation's domain (e.g. a raw K_A <= 0): outside the support
        if not self.param.in_domain(theta):
            return -np.inf, 0.0
        lp = self.prior.logpdf(theta)
        if not np.isfinite(lp):
            return -np.inf, 0.0
        K, A0 = self.param.cell_parameters(theta)
        try:
            ll = self.loglike(K, A0)
        except vmenv.SimulationError as exc:
            self.n_failed += 1
            if self.warn:
                warnings.warn(f"forward model failed at theta={np.round(theta, 4).tolist()} ({exc}); "
                              f"log-likelihood set to -inf ({self.n_failed} failures so far in this process)",
                              ForwardModelWarning, stacklevel=3)
            return -np.inf, 1.0
        if not np.isfinite(ll):
            self.n_failed += 1
            if self.warn:
                warnings.warn(f"non-finite log-likelihood at theta={np.round(theta, 4).tolist()}; set to -inf "
                              f"({self.n_failed} failures so far in this process)", ForwardModelWarning,
                              stacklevel=3)
            return -np.inf, 1.0
        return lp + ll, 0.0

    def log_prob(self, theta):
        return self._evaluate(np.asarray(theta, dtype=float))[0]

    def __call__(self, theta):
        return self._evaluate(np.asarray(theta, dtype=float))

    def log_likelihood(self, theta):
        """Log-likelihood only (no prior); -inf on failure, which is counted in
        ``n_failed`` (and warned about unless silenced) like in :meth:`log_prob`."""
        theta = np.asarray(theta, dtype=float)
        if not self.param.in_domain(theta):
            return -np.inf
        K, A0 = self.param.cell_parameters(theta)
        try:
            ll = float(self.loglike(K, A0))
        except vmenv.SimulationError as exc:
            ll, why = -np.inf, str(exc)
        else:
            why = "non-finite log-likelihood"
        if not np.isfinite(ll):
            self.n_failed += 1
            if self.warn:
                warnings.warn(f"forward model failed at theta={np.round(theta, 4).tolist()} ({why}); "
                              f"log-likelihood set to -inf ({self.n_failed} failures so far in this process)",
                              ForwardModelWarning, stacklevel=2)
            return -np.inf
        return ll
