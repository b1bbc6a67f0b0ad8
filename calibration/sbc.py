"""Simulation-based calibration (Talts et al. 2018).

For each replicate, draw ``theta*`` from the prior, simulate noisy data, compute the
posterior and the rank of ``theta*`` among posterior draws; if the whole pipeline (prior,
simulator, likelihood, posterior computation) is right, the normalised ranks are uniform.

:func:`sbc_importance` computes each posterior by self-normalised importance sampling from a
bank of prior simulations shared by all replicates (one forward run per prior draw, then
only Gaussian likelihood evaluations), which makes SBC cheap enough for the test suite; the
normalised rank is then the weighted posterior CDF at ``theta*``.  :func:`sbc_emcee` does
the same with the emcee driver (slower).  :func:`uniformity_pvalues` gives, per coordinate,
the Kolmogorov-Smirnov p-value and the chi-square p-value of a rank histogram.
"""

from __future__ import annotations

import numpy as np
from scipy import stats
from scipy.special import logsumexp

import vmenv

from .forward import add_noise
from .likelihood import GaussianLikelihood
from .parallel import as_map

__all__ = ["sbc_importance", "sbc_emcee", "uniformity_pvalues"]


class _Trajectory:
    def __init__(self, param, model):
        self.param, self.model = param, model

    def __call__(self, theta):
        K, A0 = self.param.cell_parameters(theta)
        try:
            return self.model.run(K, A0)
        except vmenv.SimulationError:
            return None


def uniformity_pvalues(u, n_bins=10):
    """``{"ks": [...], "chi2": [...]}`` p-values of uniformity on [0, 1], per column of u."""
    u = np.atleast_2d(np.asarray(u, dtype=float))
    if u.shape[0] == 1:
        u = u.T
    ks = [float(stats.kstest(col, "uniform").pvalue) for col in u.T]
    chi = []
    for col in u.T:
        counts, _ = np.histogram(col, bins=n_bins, range=(0, 1))
        chi.append(float(stats.chisquare(counts).pvalue))
    return {"ks": ks, "chi2": chi}


def sbc_importance(param, prior, model, sigma, *, n_rep=100, n_bank=1000, seed=0, pool=None, sigma_fit=None):
    """SBC by importance sampling; returns dict with ``u`` (n_rep, k) normalised ranks of the
    identifiable coordinates, ``pvalues``, ``ess`` per replicate, ``names``.

    ``sigma_fit`` (default ``sigma``) is the noise the posterior assumes; a value different
    from the data's ``sigma`` is a deliberately misspecified model (a negative control).
    """
    if int(n_rep) < 10 or int(n_bank) < 50:
        raise ValueError(f"need n_rep >= 10 and n_bank >= 50, got {n_rep}, {n_bank}")
    sigma_fit = sigma if sigma_fit is None else sigma_fit
    rng = np.random.default_rng(seed)
    mapper = as_map(pool)
    sim = _Trajectory(param, model)
    bank_theta = prior.sample(rng, int(n_bank))
    bank_x = mapper(sim, list(bank_theta))
    ok = np.array([x is not None for x in bank_x])
    if ok.mean() < 0.99:
        raise RuntimeError(f"{np.sum(~ok)} of {n_bank} prior simulations failed; narrow the SBC prior")
    bank_theta = bank_theta[ok]
    bank_x = np.array([x for x in bank_x if x is not None])
    bank_f = param.many(param.identifiable, bank_theta)
    true_theta = prior.sample(rng, int(n_rep))
    true_x = mapper(sim, list(true_theta))
    u, ess = [], []
    for th, x in zip(true_theta, true_x):
        if x is None:
            continue
        y = add_noise(x, sigma, rng)
        like = GaussianLikelihood(model, y, sigma_fit)
        logw = np.array([like.from_prediction(xb) for xb in bank_x])
        w = np.exp(logw - logsumexp(logw))
        ess.append(1.0 / float(np.sum(w * w)))
        f = param.identifiable(th)
        u.append([float(np.sum(w[bank_f[:, k] < f[k]])) for k in range(f.size)])
    u = np.array(u)
    return {"u": u, "pvalues": uniformity_pvalues(u), "ess": np.array(ess), "names": param.identifiable_names}


def sbc_emcee(posterior_factory, param, prior, model, sigma, *, n_rep=20, n_walkers=None, n_steps=300, burn=100,
              n_draws=50, seed=0, progress=False):
    """SBC with the emcee driver: ``posterior_factory(frames) -> Posterior``; one ensemble per
    replicate started at its own prior draw; ranks among ``n_draws`` thinned draws."""
    from .mcmc import initial_ball, run_ensembles

    rng = np.random.default_rng(seed)
    sim = _Trajectory(param, model)
    nw = n_walkers or 2 * param.ndim + 2
    ranks = []
    for r in range(int(n_rep)):
        th = prior.sample(rng, 1)[0]
        x = sim(th)
        if x is None:
            continue
        post = posterior_factory(add_noise(x, sigma, rng))
        sd = np.array([getattr(c, "sd", 1.0) for c in prior.components]) * 0.05
        init = initial_ball(th, sd, 1, nw, rng.integers(2**32))
        init = np.clip(init, *_native_bounds(prior))
        run = run_ensembles(post, init, n_steps, seed=int(rng.integers(2**32)), progress=progress, names=param.names)
        draws = run.flat(burn)
        draws = draws[np.linspace(0, len(draws) - 1, n_draws).astype(int)]
        f_true = param.identifiable(th)
        f = param.many(param.identifiable, draws)
        ranks.append(np.sum(f < f_true, axis=0) / n_draws)
    u = np.array(ranks)
    return {"u": u, "pvalues": uniformity_pvalues(u, n_bins=5), "names": param.identifiable_names}


def _native_bounds(prior):
    b = prior.bounds()
    width = b[:, 1] - b[:, 0]
    eps = np.where(np.isfinite(width), 1e-6 * width, 0.0)
    return b[:, 0] + eps, b[:, 1] - eps
