"""Diagnostics: arviz conversion (netCDF), R-hat / ESS / summaries, plots, and the gauge
diagnostics that standard ones miss.

Standard diagnostics can look fine while walkers drift along the flat gauge orbit (the
likelihood is exactly constant there: only the prior bounds the drift).  The gauge
diagnostics measure, in the ``B = K_A A0`` plane where the orbit is the straight direction
``(1, ..., 1)``:

* :func:`orbit_spread` -- spread along the orbit and across it (their ratio is the ridge);
* :func:`spread_growth` -- the along-orbit spread over the first n steps, for growing n
  (a random walk on a flat ridge keeps spreading until the prior stops it);
* ``Prior.at_bound_fraction`` -- samples piled up at the prior bounds;
* :func:`prior_width_ratio` -- posterior over prior width along the orbit (about 1: the
  data say nothing along it);
* :func:`likelihood_slices` -- the log-likelihood along ``<B>`` (exactly flat) and across it.
"""

from __future__ import annotations

import numpy as np

__all__ = ["to_datatree", "save_netcdf", "convergence", "summary_table", "orbit_spread", "spread_growth",
           "prior_width_ratio", "likelihood_slices", "ess_per_second", "ess_tau", "chain_length_check", "total_spread",
           "interval_contains", "pair_plot",
           "ridge_plot", "trace_plot"]


def to_datatree(run, param, *, burn=0, thin=1, derived=True):
    """An arviz DataTree: ``chain`` = ensemble, ``draw`` = (step, walker) step-major.

    With ``derived``, the gauge-invariant quantities ``logK_g``, ``dB_g`` and the gauge
    pressure ``P_g`` are added as variables (prefixed ``inv_`` when they clash).
    """
    import arviz as az

    s = run.samples(burn, thin)
    post = {name: s[..., i] for i, name in enumerate(param.names)}
    if derived:
        pg = param.many(lambda th: np.array([param.gauge_pressure(th)]), s)[..., 0]
        inv = param.many(param.identifiable, s)
        for i, name in enumerate(param.identifiable_names):
            key = name if name not in post else f"inv_{name}"
            post[key] = inv[..., i]
        post["P_g"] = pg
    lp = run.log_prob[:, burn::thin].reshape(s.shape[0], -1)
    dt = az.from_dict({"posterior": post, "sample_stats": {"lp": lp}})
    dt.attrs["parameterisation"] = param.kind
    return dt


def save_netcdf(dt, path):
    """Write a DataTree to netCDF (h5netcdf engine: no netCDF C library needed)."""
    dt.to_netcdf(str(path), engine="h5netcdf")
    return path


def convergence(dt, var_names=None):
    """``(rhat, ess_bulk)`` dicts per variable (rank-normalised split R-hat over chains)."""
    import arviz as az

    rh = az.rhat(dt, var_names=var_names)
    es = az.ess(dt, var_names=var_names)
    rh = rh.posterior if hasattr(rh, "posterior") else rh
    es = es.posterior if hasattr(es, "posterior") else es
    return ({k: float(rh[k].values) for k in rh.data_vars}, {k: float(es[k].values) for k in es.data_vars})


def summary_table(dt, var_names=None):
    """arviz summary (mean, sd, interval, ESS, R-hat) as a pandas DataFrame."""
    import arviz as az

    return az.summary(dt, var_names=var_names, ci_prob=0.95)


def _b_plane(param, samples):
    s = np.asarray(samples, dtype=float).reshape(-1, param.ndim)
    return np.array([param.to_logkb(th)[1] for th in s])


def orbit_spread(param, samples):
    """``(along, across)``: standard deviation of ``B`` along the unit orbit direction
    ``(1,..,1)/sqrt(G)`` and the largest standard deviation orthogonal to it."""
    B = _b_plane(param, samples)
    G = B.shape[1]
    e = np.ones(G) / np.sqrt(G)
    along = float(np.std(B @ e))
    rest = B - np.outer(B @ e, e)
    if G == 1:
        return along, 0.0
    ev = np.linalg.eigvalsh(np.atleast_2d(np.cov(rest, rowvar=False)))
    return along, float(np.sqrt(max(ev.max(), 0.0)))


def total_spread(param, samples):
    """Largest standard deviation of the samples in the ``B`` plane (any direction)."""
    B = _b_plane(param, samples)
    ev = np.linalg.eigvalsh(np.atleast_2d(np.cov(B, rowvar=False)))
    return float(np.sqrt(max(ev.max(), 0.0)))


def spread_growth(run, param, *, burn=0, n_points=6):
    """Along-orbit spread of the draws of steps ``burn..n`` for growing ``n``; returns
    ``(steps, spread)``."""
    steps = np.unique(np.geomspace(max(burn + 4, 2), run.n_steps, n_points).astype(int))
    spread = [orbit_spread(param, run.chains[:, burn:n])[0] for n in steps]
    return steps, np.array(spread)


def prior_width_ratio(param, samples, prior, *, n_prior=4000, seed=0):
    """Posterior over prior standard deviation along the orbit."""
    ps = prior.sample(np.random.default_rng(seed), n_prior)
    return orbit_spread(param, samples)[0] / orbit_spread(param, ps)[0]


def likelihood_slices(posterior, theta_ref, *, along=(-2.0, 2.0), across=(-0.3, 0.3), n=9):
    """Log-likelihood through ``theta_ref`` (a point of a log-K/B parameterisation) along the
    orbit (``B -> B + s (1,..,1)``) and across it (``B_g -> B_g + s (g - mean)`` contrast),
    other parameters held; returns dict of arrays ``s_along, ll_along, s_across, ll_across``."""
    p = posterior.param
    u, B = p.to_logkb(theta_ref)
    G = B.size
    d_across = np.arange(G) - (G - 1) / 2.0
    d_across = d_across / np.linalg.norm(d_across)
    out = {}
    for key, (lo, hi), d in (("along", along, np.ones(G)), ("across", across, d_across)):
        s = np.linspace(lo, hi, n)
        ll = []
        for si in s:
            th = p.from_logkb(u, B + si * d)
            ll.append(posterior.log_likelihood(th))
        out[f"s_{key}"] = s
        out[f"ll_{key}"] = np.array(ll)
    return out


def ess_per_second(dt, var_names, runtime_s):
    """Minimum bulk ESS (arviz) over ``var_names`` divided by the sampling time."""
    _, ess = convergence(dt, var_names)
    return min(ess.values()) / runtime_s, ess


def ess_tau(run, param, *, burn=0, per_ensemble=False):
    """ESS of the identifiable quantities ``(logK_g, dB_g)`` the emcee way:
    ``n_ensembles * n_walkers * n_steps / tau`` with ``tau`` the integrated autocorrelation
    time (walker-averaged, per ensemble, then averaged).

    arviz's ESS of step-major flattened ensemble draws overestimates badly when walkers are
    stuck (consecutive draws are different walkers); this estimate does not.
    Returns ``(ess (k,), tau (k,))``, and with ``per_ensemble`` also emcee's tau of each
    ensemble ``(n_ens, k)`` as estimated (nan for a walker that never moved).
    """
    import emcee

    c = run.chains[:, burn:]
    inv = param.many(param.identifiable, c)  # (n_ens, n_steps, n_walk, k)
    with np.errstate(invalid="ignore", divide="ignore"):
        # tol=0: no "chain shorter than 50 tau" check here; chain_length_check reports it once
        taus = np.array([emcee.autocorr.integrated_time(e, tol=0) for e in inv])
    per_ens = taus
    # a walker that never moves has an undefined (nan) tau: count it as one draw per walker
    taus = np.where(np.isfinite(taus), taus, c.shape[1])
    tau = np.minimum(np.mean(taus, axis=0), c.shape[1])
    n = c.shape[0] * c.shape[1] * c.shape[2]
    return (n / tau, tau, per_ens) if per_ensemble else (n / tau, tau)


def chain_length_check(tau, n_steps, *, tol=50):
    """emcee's rule of thumb for a reliable autocorrelation-time estimate, ``n_steps >= tol *
    tau`` (what ``emcee.autocorr.integrated_time`` warns about, once per call), as one dict:
    ``n_steps``, ``tol``, ``tau_max`` (largest finite tau), ``steps_per_tau`` (``n_steps /
    tau_max``), ``n_short`` of ``n_quantities`` taus with ``tol * tau > n_steps`` and
    ``shorter_than_tol_tau``."""
    tau = np.asarray(tau, dtype=float).ravel()
    fin = tau[np.isfinite(tau)]
    tau_max = float(fin.max()) if fin.size else float("nan")
    short = int(np.sum(tol * fin > n_steps))
    return {"n_steps": int(n_steps), "tol": tol, "tau_max": tau_max,
            "steps_per_tau": float(n_steps / tau_max) if fin.size else float("nan"),
            "n_short": short, "n_quantities": int(tau.size), "shorter_than_tol_tau": short > 0}


def interval_contains(samples, truth, prob=0.95):
    """Per coordinate: is ``truth`` inside the central ``prob`` interval of ``samples``?"""
    s = np.asarray(samples, dtype=float).reshape(-1, len(truth))
    lo, hi = np.quantile(s, [(1 - prob) / 2, (1 + prob) / 2], axis=0)
    t = np.asarray(truth, dtype=float)
    return (t >= lo) & (t <= hi), lo, hi


# --------------------------------------------------------------------------------------
# plots (matplotlib; Agg-safe)
# --------------------------------------------------------------------------------------


def pair_plot(samples, names, *, truth=None, title=None, max_points=4000, seed=0, color="C0"):
    """Lower-triangle scatter matrix with marginal histograms; returns the figure."""
    import matplotlib.pyplot as plt

    s = np.asarray(samples, dtype=float).reshape(-1, len(names))
    if s.shape[0] > max_points:
        s = s[np.random.default_rng(seed).choice(s.shape[0], max_points, replace=False)]
    k = len(names)
    fig, axes = plt.subplots(k, k, figsize=(2.2 * k, 2.2 * k), squeeze=False)
    for i in range(k):
        for j in range(k):
            ax = axes[i, j]
            if j > i:
                ax.axis("off")
                continue
            if i == j:
                ax.hist(s[:, i], bins=40, color=color, alpha=0.7)
                if truth is not None:
                    ax.axvline(truth[i], color="k", lw=1)
            else:
                ax.plot(s[:, j], s[:, i], ".", ms=1, alpha=0.3, color=color)
                if truth is not None:
                    ax.plot(truth[j], truth[i], "k+", ms=10)
            if i == k - 1:
                ax.set_xlabel(names[j])
            if j == 0 and i > 0:
                ax.set_ylabel(names[i])
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return fig


def ridge_plot(raw_before, raw_after, truth_K, truth_A0, *, ax=None, max_points=4000, seed=0):
    """Samples on the ``(A0_0, A0_1)`` plane before and after re-gauging, with the exact
    gauge orbit through the truth, ``A0_g = A0_g* + P0 / K_g*``."""
    import matplotlib.pyplot as plt

    if ax is None:
        _, ax = plt.subplots(figsize=(5.5, 5))
    rng = np.random.default_rng(seed)
    for s, label, c in ((raw_before, "no gauge fixing", "C0"), (raw_after, "re-gauged", "C3")):
        s = np.asarray(s).reshape(-1, np.shape(s)[-1])
        if s.shape[0] > max_points:
            s = s[rng.choice(s.shape[0], max_points, replace=False)]
        G = s.shape[1] // 2
        ax.plot(s[:, G], s[:, G + 1], ".", ms=2, alpha=0.4, color=c, label=label)
    sb = np.asarray(raw_before).reshape(-1, np.shape(raw_before)[-1])
    G = sb.shape[1] // 2
    # position along the orbit of each sample, read off type 0: P0 = K_0* (A0_0 - A0_0*)
    p0 = (sb[:, G] - truth_A0[0]) * truth_K[0]
    P0 = np.linspace(np.quantile(p0, 0.0), np.quantile(p0, 1.0), 50)
    ax.plot(truth_A0[0] + P0 / truth_K[0], truth_A0[1] + P0 / truth_K[1], "k--", lw=1, label="gauge orbit of the truth")
    ax.plot(truth_A0[0], truth_A0[1], "k*", ms=10, label="truth")
    ax.set_xlabel("$A_{0}$ of type 0")
    ax.set_ylabel("$A_{0}$ of type 1")
    ax.legend(fontsize=8)
    return ax


def trace_plot(run, names, *, burn=0, title=None):
    """Trace of every walker of every ensemble (one colour per ensemble)."""
    import matplotlib.pyplot as plt

    k = len(names)
    fig, axes = plt.subplots(k, 1, figsize=(8, 1.6 * k), sharex=True, squeeze=False)
    for i in range(k):
        ax = axes[i, 0]
        for e in range(run.n_ensembles):
            ax.plot(run.chains[e, :, :, i], color=f"C{e}", lw=0.3, alpha=0.5)
        if burn:
            ax.axvline(burn, color="k", ls=":", lw=1)
        ax.set_ylabel(names[i])
    axes[-1, 0].set_xlabel("step")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return fig
