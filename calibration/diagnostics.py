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

import vmenv
from vmenv.errors import InputError

__all__ = ["to_datatree", "abc_to_datatree", "rhat_between_ensembles", "ENSEMBLE_ESS_NOTE", "save_netcdf", "convergence", "summary_table", "orbit_spread", "spread_growth",
           "prior_width_ratio", "likelihood_slices", "ess_per_second", "ess_tau", "chain_length_check", "total_spread",
           "interval_contains", "pair_plot",
           "ridge_plot", "trace_plot"]


ENSEMBLE_ESS_NOTE = (
    "chain = (ensemble, walker) flattened (chain index = ensemble * n_walkers + walker; the coordinates "
    "'ensemble' and 'walker' along chain say which), draw = step. ESS and R-hat are arviz's rank-normalised "
    "multi-chain estimators with every walker as a chain: the autocorrelation is averaged over walkers, as "
    "emcee's integrated autocorrelation time is (Goodman & Weare 2010; emcee docs, 'Autocorrelation "
    "analysis'), so ESS ~ n_steps * n_walkers * n_ensembles / tau and it cannot exceed the number of draws. "
    "Walkers of one ensemble are not independent (each move uses the others), so R-hat over walkers is a "
    "between-walker mixing check; R-hat between the independent ensembles: calibration.diagnostics.rhat_between_ensembles.")


def _accepted(run, burn, thin):
    """Did each walker move at each kept step (chains (n_ens, n_steps, n_walk, ndim))?"""
    c = run.chains
    moved = np.zeros(c.shape[:3], dtype=bool)
    moved[:, 1:] = np.any(c[:, 1:] != c[:, :-1], axis=-1)
    return moved[:, burn::thin]


def _walker_major(a):
    """(n_ens, n_steps, n_walk, ...) -> (n_ens * n_walk, n_steps, ...): every walker a chain."""
    a = np.moveaxis(np.asarray(a), 2, 1)
    return a.reshape((a.shape[0] * a.shape[1],) + a.shape[2:])


class _Predictions:
    """Forward runs of the distinct draws (emcee repeats a walker's state when a proposal
    is rejected, so at low acceptance most draws are repeats): ``theta -> positions``."""

    def __init__(self, posterior):
        self.post = posterior
        self.cache = {}
        self.n_failed = 0

    def __call__(self, theta):
        key = np.asarray(theta, dtype=float).tobytes()
        if key not in self.cache:
            K, A0 = self.post.param.cell_parameters(theta)
            try:
                self.cache[key] = self.post.loglike.model.run(K, A0)
            except vmenv.SimulationError:  # a failed run: counted, NaN in the groups
                self.n_failed += 1
                self.cache[key] = None
        return self.cache[key]


def to_datatree(run, param, *, burn=0, thin=1, derived=True, posterior=None, prior=None, n_prior=500,
                predictive=True, seed=0):
    """An arviz DataTree of an emcee run, with the walker dimension kept.

    ``chain`` = (ensemble, walker) flattened, ``draw`` = step (after ``burn``, every
    ``thin``-th); see :data:`ENSEMBLE_ESS_NOTE`, also stored in ``attrs["ess_method"]``:
    arviz's ESS and R-hat then treat every walker as a chain, which follows emcee's guidance
    (the walker-averaged integrated autocorrelation time, ESS ~ n_steps n_walkers / tau).
    (Flattening walkers into draws instead makes neighbouring draws different walkers and
    overstates the ESS by 20-30x at low acceptance.)

    Groups: ``posterior`` (the sampled coordinates; with ``derived`` also the
    gauge-invariant ``logK_g``, ``dB_g``, prefixed ``inv_`` when they clash, and ``P_g``),
    ``sample_stats`` (``lp``, ``accepted``: did the walker move at that step; the mean
    acceptance per ensemble in attrs), and with ``posterior`` (a
    :class:`~calibration.likelihood.Posterior` with a Gaussian likelihood):
    ``log_likelihood`` (``positions``: per observed coordinate, dims frame, vertex, xy,
    for PSIS-LOO), ``observed_data`` (the observed positions) and, with ``predictive``,
    ``posterior_predictive`` (each draw's trajectory plus fresh noise, seeded by ``seed``);
    with ``prior``, ``prior`` (``n_prior`` prior draws, one chain).  The forward model is run
    once per distinct draw.
    """
    from arviz_base import from_dict

    n_ens, n_steps, n_walk, ndim = run.chains.shape
    c = _walker_major(run.chains[:, burn::thin])  # (chains, draws, ndim)
    if c.shape[1] < 1:
        raise InputError(f"burn={burn} leaves no draws of the {n_steps} steps")
    post = {name: c[..., i] for i, name in enumerate(param.names)}
    if derived:
        post.update(_derived(param, c, post))
    lp = _walker_major(run.log_prob[:, burn::thin])
    acc = _walker_major(_accepted(run, burn, thin))
    groups = {"posterior": post, "sample_stats": {"lp": lp, "accepted": acc}}
    dims = {}
    obs_dims = ["frame", "vertex", "xy"]
    n_pred_failed = 0
    if posterior is not None:
        like = posterior.loglike
        if not hasattr(like, "pointwise"):
            raise InputError("the log_likelihood group needs a likelihood with pointwise(); "
                             f"{type(like).__name__} has none")
        pred = _Predictions(posterior)
        rng = np.random.default_rng(seed)
        shape = c.shape[:2] + like.frames.shape
        ll = np.full(shape, np.nan)
        pp = np.full(shape, np.nan) if predictive else None
        for i in range(c.shape[0]):
            for j in range(c.shape[1]):
                x = pred(c[i, j])
                if x is None:
                    continue
                ll[i, j] = like.pointwise(x)
                if predictive:
                    pp[i, j] = x + like.sigma * rng.standard_normal(x.shape)
        n_pred_failed = pred.n_failed
        groups["log_likelihood"] = {"positions": ll}
        groups["observed_data"] = {"positions": like.frames}
        if predictive:
            groups["posterior_predictive"] = {"positions": pp}
        dims["positions"] = obs_dims
    if prior is not None:
        pr = prior.sample(np.random.default_rng(seed), int(n_prior))[None]
        pri = {name: pr[..., i] for i, name in enumerate(param.names)}
        if derived:
            pri.update(_derived(param, pr, pri))
        groups["prior"] = pri
    # check_conventions=False: many walkers and few steps (chain longer than draw) is normal here
    dt = from_dict(groups, dims=dims, check_conventions=False)
    chain_ens = np.repeat(np.arange(n_ens), n_walk)
    chain_walk = np.tile(np.arange(n_walk), n_ens)
    steps = np.arange(n_steps)[burn::thin]
    for g in ("posterior", "sample_stats", "log_likelihood", "posterior_predictive"):
        if g in dt.children:
            dt[g] = dt[g].to_dataset().assign_coords(ensemble=("chain", chain_ens), walker=("chain", chain_walk),
                                                     step=("draw", steps))
    dt.attrs["parameterisation"] = param.kind
    dt.attrs["ess_method"] = ENSEMBLE_ESS_NOTE
    dt.attrs["n_ensembles"] = int(n_ens)
    dt.attrs["n_walkers"] = int(n_walk)
    dt.attrs["burn"] = int(burn)
    dt.attrs["thin"] = int(thin)
    dt.attrs["acceptance_per_ensemble"] = [float(a) for a in run.acceptance]
    dt.attrs["n_forward_failed"] = int(getattr(run, "n_failed", 0))
    dt.attrs["n_forward_failed_predictions"] = int(n_pred_failed)
    return dt


def _derived(param, s, existing):
    out = {}
    inv = param.many(param.identifiable, s)
    for i, name in enumerate(param.identifiable_names):
        if param.gauge_fixed and name in existing:  # the sampled coordinates are the invariant ones
            continue
        key = name if name not in existing else f"inv_{name}"
        out[key] = inv[..., i]
    out["P_g"] = param.many(lambda th: np.array([param.gauge_pressure(th)]), s)[..., 0]
    return out


def rhat_between_ensembles(run, param, *, burn=0):
    """Rank-normalised split R-hat of the identifiable quantities with each *ensemble* as a
    chain (its walkers pooled per step): independent chains, unlike the walkers of one
    ensemble.  Returns ``{name: rhat}``."""
    import arviz_stats  # noqa: F401  (registers the accessor)
    from arviz_stats.base import array_stats

    inv = param.many(param.identifiable, run.chains[:, burn:])  # (n_ens, n_steps, n_walk, k)
    # pool walkers into draws within an ensemble: only between-ensemble differences matter here
    pooled = inv.reshape(inv.shape[0], -1, inv.shape[-1])
    return {n: float(array_stats.rhat(pooled[..., i], chain_axis=0, draw_axis=1))
            for i, n in enumerate(param.identifiable_names)}


def abc_to_datatree(res, param, *, n_draws=None, seed=0):
    """An arviz DataTree of an ABC result: ``posterior`` = ``n_draws`` (default: the number
    of particles) draws resampled by weight (one chain; with the derived gauge-invariant
    quantities), ``sample_stats`` (``distance`` of each draw), ``particles`` (the weighted
    population: ``theta``, ``weight``, ``distance``) and the run's schedule in attrs
    (``epsilons``, ``ess``, ``acceptance``, ``n_sims``, ``n_failed``, ``stopped_early``)."""
    from arviz_base import from_dict

    n = len(res.weights) if n_draws is None else int(n_draws)
    rng = np.random.default_rng(seed)
    idx = rng.choice(len(res.weights), n, p=res.weights)
    s = res.particles[idx][None]
    post = {name: s[..., i] for i, name in enumerate(param.names)}
    post.update(_derived(param, s, post))
    dt = from_dict({"posterior": post, "sample_stats": {"distance": res.distances[idx][None]}},
                   check_conventions=False)
    import xarray as xr

    dt["particles"] = xr.Dataset({"theta": (("particle", "parameter"), res.particles),
                                  "weight": (("particle",), res.weights),
                                  "distance": (("particle",), res.distances)},
                                 coords={"parameter": list(param.names)})
    dt.attrs.update(parameterisation=param.kind, method="abc_smc",
                    epsilons=[float(e) if np.isfinite(e) else -1.0 for e in res.epsilons],
                    ess=[float(e) for e in res.ess], acceptance=[float(a) for a in res.acceptance],
                    n_sims=int(res.n_sims), n_failed=int(res.n_failed),
                    stopped_early=int(bool(getattr(res, "stopped_early", False))),
                    note="epsilons[0] = -1 stands for the prior generation's infinite threshold")
    return dt


def save_netcdf(dt, path):
    """Write a DataTree to netCDF (h5netcdf engine: no netCDF C library needed), atomically
    (a temporary file in the same folder, then ``os.replace``)."""
    from vmenv.data.atomic import atomic_path, ensure_room

    # HDF5 crashes the process after a failed write: never let it meet a full disk
    ensure_room(path, sum(int(node.dataset.nbytes) for node in dt.subtree))
    with atomic_path(path) as tmp:
        dt.to_netcdf(str(tmp), engine="h5netcdf")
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


def tau_reliability(chain_check, rhat_walkers, *, rhat_tol=1.1):
    """Can the tau-based ESS be trusted?  ``(reliable, reason)``.

    Two ways it cannot: the chain is shorter than emcee's ``tol`` x tau (``chain_check``
    from :func:`chain_length_check`; tau from a short chain is biased low), or the walkers
    have not mixed (some walker R-hat in ``rhat_walkers`` above ``rhat_tol``): emcee's tau
    averages autocorrelation functions taken about each walker's own mean, so spread
    *between* walkers, which arviz's walker-chain ESS counts, is invisible to it and the
    tau-based ESS overstates.  ``reason`` is "" when reliable."""
    why = []
    if chain_check["shorter_than_tol_tau"]:
        why.append(f"the chain is {chain_check['steps_per_tau']:.0f} x its longest autocorrelation time, below "
                   f"emcee's {chain_check['tol']} x")
    worst = max(rhat_walkers.values()) if rhat_walkers else float("nan")
    if not worst <= rhat_tol:
        why.append(f"the walkers have not mixed (walker R-hat up to {worst:.2f} > {rhat_tol}), and tau does not see "
                   "the spread between walkers")
    return not why, "; ".join(why)


def interval_contains(samples, truth, prob=0.95):
    """Per coordinate: is ``truth`` inside the central ``prob`` interval of ``samples``?"""
    s = np.asarray(samples, dtype=float).reshape(-1, len(truth))
    lo, hi = np.quantile(s, [(1 - prob) / 2, (1 + prob) / 2], axis=0)
    t = np.asarray(truth, dtype=float)
    return (t >= lo) & (t <= hi), lo, hi


# --------------------------------------------------------------------------------------
# plots (matplotlib Figure objects, never pyplot: no global state, no backend switched, so
# they are safe in a notebook with inline figures and in a headless process alike)
# --------------------------------------------------------------------------------------


def figure(**kwargs):
    """A ``matplotlib.figure.Figure`` outside pyplot (nothing to close; shown inline by
    Jupyter when it is a cell's value; saved with ``savefig``)."""
    from matplotlib.figure import Figure

    return Figure(**kwargs)


def pair_plot(samples, names, *, truth=None, title=None, max_points=4000, seed=0, color="C0"):
    """Lower-triangle scatter matrix with marginal histograms; returns the figure."""
    s = np.asarray(samples, dtype=float).reshape(-1, len(names))
    if s.shape[0] > max_points:
        s = s[np.random.default_rng(seed).choice(s.shape[0], max_points, replace=False)]
    k = len(names)
    fig = figure(figsize=(2.2 * k, 2.2 * k))
    axes = fig.subplots(k, k, squeeze=False)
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
            if i == j:
                ax.set_ylabel("count" if j == 0 else "")
    from matplotlib.lines import Line2D

    handles = [Line2D([], [], ls="", marker="s", color=color, alpha=0.7, label=f"posterior samples ({s.shape[0]:,})")]
    if truth is not None:
        handles.append(Line2D([], [], color="k", marker="+", ms=10, lw=1, label="truth"))
    axes[0, k - 1].legend(handles=handles, loc="upper right", fontsize=8, frameon=False)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return fig


def ridge_plot(raw_before, raw_after, truth_K, truth_A0, *, ax=None, max_points=4000, seed=0, zpg_point=None):
    """Samples on the ``(A0_0, A0_1)`` plane before and after re-gauging, with the exact
    gauge orbit through the truth, ``A0_g = A0_g* + P0 / K_g*``, and (``zpg_point``, the
    truth's target areas in the ZPG) where that orbit meets the ZPG slice."""
    if ax is None:
        ax = figure(figsize=(5.5, 5)).subplots()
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
    if zpg_point is not None:
        ax.plot(zpg_point[0], zpg_point[1], "D", mfc="none", mec="C2", ms=9, mew=2,
                label="truth's orbit in the ZPG (where re-gauged samples go)")
    ax.set_xlabel("$A_{0}$ of type 0")
    ax.set_ylabel("$A_{0}$ of type 1")
    ax.legend(fontsize=8)
    return ax


def trace_plot(run, names, *, burn=0, title=None):
    """Trace of every walker of every ensemble (one colour per ensemble)."""
    k = len(names)
    fig = figure(figsize=(9.5, 1.6 * k))
    axes = fig.subplots(k, 1, sharex=True, squeeze=False)
    for i in range(k):
        ax = axes[i, 0]
        for e in range(run.n_ensembles):
            ax.plot(run.chains[e, :, :, i], color=f"C{e}", lw=0.3, alpha=0.5)
        if burn:
            ax.axvline(burn, color="k", ls=":", lw=1)
        ax.set_ylabel(names[i])
    axes[-1, 0].set_xlabel("step")
    from matplotlib.lines import Line2D

    handles = [Line2D([], [], color=f"C{e}", lw=1.5, label=f"ensemble {e + 1} (every walker)")
               for e in range(run.n_ensembles)]
    if burn:
        handles.append(Line2D([], [], color="k", ls=":", lw=1, label="end of burn-in"))
    axes[0, 0].legend(handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=7, frameon=False)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return fig
