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
from vmenv.errors import InputError

from .forward import NeedsT1, add_noise
from .likelihood import GaussianLikelihood
from .parallel import as_map

__all__ = ["sbc_importance", "sbc_emcee", "uniformity_pvalues", "SBCWarning"]


class _Trajectory:
    """``theta -> trajectory`` or None where the engine cannot simulate it; counts, in this
    process, the failures that were a collapsing edge (:class:`~calibration.forward.NeedsT1`)."""

    def __init__(self, param, model):
        self.param, self.model = param, model
        self.n_needs_t1 = 0

    def __call__(self, theta):
        K, A0 = self.param.cell_parameters(theta)
        try:
            return self.model.run(K, A0)
        except NeedsT1:
            self.n_needs_t1 += 1
            return None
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


def sbc_importance(param, prior, model, sigma, *, n_rep=100, n_bank=1000, seed=0, pool=None, sigma_fit=None,
                   min_ess=20):
    """SBC by importance sampling; returns dict with ``u`` (n_rep, k) normalised ranks of the
    identifiable coordinates, ``pvalues``, ``ess`` per replicate, ``names``.

    ``sigma_fit`` (default ``sigma``) is the noise the posterior assumes; a value different
    from the data's ``sigma`` is a deliberately misspecified model (a negative control).
    An :class:`SBCWarning` says so when the median importance ESS is below ``min_ess``.
    """
    if int(n_rep) < 10 or int(n_bank) < 50:
        raise InputError(f"need n_rep >= 10 and n_bank >= 50, got {n_rep}, {n_bank}")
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
    ess = np.array(ess)
    if np.median(ess) < min_ess:
        import warnings

        warnings.warn(f"sbc_importance: median importance ESS {np.median(ess):.1f} over {ess.size} replicates is below "
                      f"{min_ess}: the bank of {bank_theta.shape[0]} prior simulations does not resolve these "
                      "posteriors (the noise is small against the prior), so the ranks and p-values mean little. "
                      "Use a larger bank, a wider noise, or sbc_emcee", SBCWarning, stacklevel=2)
    return {"u": u, "pvalues": uniformity_pvalues(u), "ess": ess, "names": param.identifiable_names}


class SBCWarning(RuntimeWarning):
    """An SBC run whose posteriors are too poorly resolved for its ranks to mean much."""


def sbc_emcee(posterior_factory, param, prior, model, sigma, *, n_rep=20, n_walkers=None, n_steps=150, burn=50,
              n_draws=50, seed=0, progress=True, start="map", sigma_fit=None, min_ess=None, pool=None):
    """SBC with the emcee driver, started away from the truth.

    For each replicate: ``theta* ~ prior``, data = simulation + noise of ``sigma``,
    ``posterior_factory(frames, sigma_fit) -> Posterior`` (``sigma_fit`` defaults to
    ``sigma``; another value is a deliberately mis-specified model, the negative control).
    The walkers never start at ``theta*``: with ``start="map"`` (default) the MAP is found
    by Nelder-Mead from the prior's centre and the walkers start in its Laplace ball (the
    demo's own start), sampled with an independence proposal from that Laplace fit plus
    differential-evolution moves; with ``start="prior"`` they are drawn from the prior.
    The rank of ``theta*`` among ``n_draws`` thinned draws is recorded per identifiable
    coordinate.

    A replicate whose tau-based ESS is below ``min_ess`` (default ``n_draws``: fewer
    effective draws than ranks, so ranks are correlated and the test loses its meaning)
    is counted in ``n_low_ess``; one :class:`SBCWarning` says so at the end.

    ``progress`` shows a bar over the replicates on stderr (with the failed prior draws so
    far); ``False`` runs silently.

    Returns dict: ``u`` (n_rep, k) normalised ranks, ``pvalues``, ``ess`` per replicate
    (minimum over coordinates), ``n_low_ess``, ``n_failed`` (prior draws the engine could not
    simulate, redrawn: the posterior gives them -inf as well, so SBC checks the prior
    restricted to what can be simulated), of which ``n_failed_needs_t1`` failed with an edge
    collapsing (the relaxation needs a T1 that a fixed-topology model cannot follow: a prior
    reaching far outside the model's domain), ``names``.  ``n_rep`` counts completed
    replicates.
    """
    import warnings

    import emcee

    from .diagnostics import ess_tau
    from .mcmc import GaussianIndependenceMove, initial_ball, initial_from_prior, run_ensembles
    from .problem import find_map, laplace_cov

    if start not in ("map", "prior"):
        raise InputError(f"start must be 'map' or 'prior', got {start!r}")
    sigma_fit = sigma if sigma_fit is None else sigma_fit
    min_ess = n_draws if min_ess is None else min_ess
    rng = np.random.default_rng(seed)
    sim = _Trajectory(param, model)
    nw = n_walkers or 2 * param.ndim + 2
    b = prior.bounds()
    centre = np.where(np.isfinite(b).all(axis=1), b.mean(axis=1), 0.0)
    ranks, esses, n_failed = [], [], 0
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=int(n_rep), desc="SBC", unit="replicate")
    while len(ranks) < int(n_rep):
        if n_failed > 10 * int(n_rep):
            raise RuntimeError(f"SBC: {n_failed} prior draws could not be simulated for {len(ranks)} replicates; "
                               "narrow the prior")
        th = prior.sample(rng, 1)[0]
        x = sim(th)
        if x is None:
            # the engine cannot simulate theta*: the posterior gives such points -inf too, so
            # SBC is run on the prior restricted to what can be simulated, consistently
            n_failed += 1
            continue
        post = posterior_factory(add_noise(x, sigma, rng), sigma_fit).silenced()
        if start == "map":
            # from the prior's centre (never the truth), or a prior draw the engine can simulate
            x0 = centre
            for cand in prior.sample(rng, 50):
                if np.isfinite(post.log_prob(x0)):
                    break
                x0 = cand
            x_map = find_map(post, x0)
            if not np.isfinite(post.log_prob(x_map)):
                x_map = x0
            try:
                cov = laplace_cov(post, x_map)
                if not np.all(np.isfinite(cov)):  # a MAP at a prior bound: the Hessian stencil saw -inf
                    raise np.linalg.LinAlgError("non-finite Laplace covariance")
                moves = [(GaussianIndependenceMove(x_map, 1.5 ** 2 * cov), 0.7), (emcee.moves.DEMove(), 0.3)]
                init = x_map + rng.standard_normal((1, nw, param.ndim)) @ (1.5 * np.linalg.cholesky(cov)).T
            except np.linalg.LinAlgError:
                cov = 1e-6 * np.eye(param.ndim)
                moves = [(emcee.moves.DEMove(), 0.8), (emcee.moves.DESnookerMove(), 0.2)]
                init = initial_ball(x_map, 1e-3, 1, nw, rng.integers(2**32))
            # near a prior bound part of the ball falls outside: pull those walkers in
            for w in range(nw):
                for shrink in (0.3, 0.1, 0.01, 1e-3, 1e-4, 1e-5, 1e-6) * 3:
                    if np.isfinite(post.log_prob(init[0, w])):
                        break
                    # shrink towards the MAP, with a fresh direction (walkers stay independent);
                    # a MAP on a prior bound has the inside on one side: |step| per coordinate
                    # pointing away from the nearest bound
                    step = rng.standard_normal(param.ndim) @ np.linalg.cholesky(cov).T
                    b = prior.bounds()
                    toward_inside = np.where(x_map - b[:, 0] < b[:, 1] - x_map, 1.0, -1.0)
                    if shrink <= 1e-3:
                        step = np.abs(step) * toward_inside
                    init[0, w] = x_map + shrink * step
        else:
            init, _ = initial_from_prior(prior, 1, nw, int(rng.integers(2**32)), posterior=post)
            moves = [(emcee.moves.DEMove(), 0.8), (emcee.moves.DESnookerMove(), 0.2)]
        run = run_ensembles(post, init, n_steps, seed=int(rng.integers(2**32)), progress=False, moves=moves,
                            names=param.names, pool=pool, warn_failures=False)
        with np.errstate(all="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore")
            esses.append(float(np.min(ess_tau(run, param, burn=burn)[0])))
        draws = run.flat(burn)
        draws = draws[np.linspace(0, len(draws) - 1, n_draws).astype(int)]
        f_true = param.identifiable(th)
        f = param.many(param.identifiable, draws)
        ranks.append((np.sum(f < f_true, axis=0) + rng.uniform(0, 1, f_true.size) * (np.sum(f == f_true, axis=0)
                                                                                     + 1)) / (n_draws + 1))
        if bar is not None:
            bar.set_postfix(failed_draws=n_failed, refresh=False)
            bar.update(1)
    if bar is not None:
        bar.close()
    u = np.array(ranks)
    ess = np.array(esses)
    n_low = int(np.sum(ess < min_ess))
    if n_low:
        warnings.warn(f"SBC: {n_low} of {ess.size} replicates have an ESS below {min_ess} (median "
                      f"{np.median(ess):.0f}); their ranks are correlated draws, so uniformity tests are optimistic. "
                      "Run longer chains or thin less", SBCWarning, stacklevel=2)
    return {"u": u, "pvalues": uniformity_pvalues(u, n_bins=10 if len(u) >= 100 else 5), "ess": ess,
            "n_low_ess": n_low, "n_failed": n_failed, "n_failed_needs_t1": sim.n_needs_t1,
            "names": param.identifiable_names}


def _native_bounds(prior):
    b = prior.bounds()
    width = b[:, 1] - b[:, 0]
    eps = np.where(np.isfinite(width), 1e-6 * width, 0.0)
    return b[:, 0] + eps, b[:, 1] - eps
