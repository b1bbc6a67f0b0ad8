"""``vmcal demo``: the gauge ridge, its collapse, and the fast gauge-fixed way.

On a synthetic data set from known parameters (a periodic tissue of two cell types relaxing
after the types switch on their own K_A and A0):

(a) emcee in ``(log K_A, B)`` without gauge fixing: a flat ridge along the gauge orbit,
    bounded only by the prior;
(b) the same samples re-gauged to the zero-average-pressure gauge: the ridge collapses;
(c) emcee directly in gauge-fixed coordinates, and in raw ``(K_A, A0)``: ESS per second of
    the identifiable quantities in each coordinate system;
(d) ABC-SMC on gauge-invariant summaries in ``(log K_A, B)``: the same ridge and collapse.

Writes figures, arviz summary tables, netCDF posteriors, the HDF5 chains and
``report.json`` into ``--out`` (default ``demo-out/``; ``vmenv demo`` writes to
``vmenv-demo-out/``), printing one line per stage as it goes.

``report.json`` is standard JSON (:func:`vmenv.data.jsonio.write_json`, written atomically):
non-finite numbers are written as ``null``; so ``abc.epsilons[0]``, the threshold of
ABC's prior generation (infinite: every particle is accepted), is ``null``.  Proposals the
engine could not simulate count as -inf; ``forward_model_failures`` records, for each run,
how many evaluations that was (counted in this process from the flags every evaluation
returns, so a pool's workers are all included), and stderr gets one line per run saying so.
Likewise ``coordinate_systems.<run>.chain_length`` records emcee's "chain shorter than 50
autocorrelation times" check, reported once per run instead of emcee's warning per call;
where it fails, or the walkers have not mixed, ``ess_tau_reliable`` is false and the run's
``ess`` (used for ESS/s and costs) is arviz's walker-chain ESS instead of the tau-based one.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import emcee
import numpy as np

from vmenv.data.atomic import savefig, write_text
from vmenv.data.provenance import provenance
from vmenv import validate
from vmenv.data.jsonio import write_json

from . import abc as abcmod
from . import data, diagnostics as diag, likelihood, mcmc, params, regauge
from .forward import RelaxationModel, invariant_summaries
from .problem import B_RANGE, LOGK_RANGE, build_problem, find_map, laplace_cov

# (ensembles, walkers, steps, burn-in) per coordinate system; ABC (ESS per generation,
# generations, simulations).  Sized so the quick demo takes about a minute of CPU and the
# full one about four to five minutes of CPU, shared by two workers (the README quotes the
# figures, `python -m benchmarks --only demo` measures them).  The gauge-fixed chains stay longer
# than emcee's 50 autocorrelation times: about 5 steps in the quick demo (with 6 walkers
# instead of 8 it grows to 7 and they fall short), 8.4 in the full one (300 steps fell short).  ABC's budget
# is the largest cost per result: the quick demo's stops on its budget, before epsilon
# reaches the distance of simulations at the truth, and says so; the full one goes further.
FULL_BUDGET = dict(rtol=1e-5, gf=(4, 8, 500, 50), logkb=(4, 12, 200, 50), raw=(4, 12, 100, 30),
                   abc=(50, 30, 40000), sl_trials=10)
QUICK_BUDGET = dict(rtol=1e-4, gf=(4, 8, 300, 30), logkb=(4, 10, 60, 10), raw=(4, 10, 40, 10),
                    abc=(30, 30, 8000), sl_trials=5)
# draws kept in the gauge-fixed DataTree (its predictive groups cost one forward run per
# draw); thinning by more than about 3 makes the independence-move chain anti-correlated,
# and arviz's ESS then exceeds the number of draws
PREDICTIVE_DRAWS = 3000

# ABC samples the prior directly; stiffnesses near the edges of LOGK_RANGE with extreme B make
# many meshes fail, so its prior on log K_A is narrower (stated in the report).
ABC_LOGK_RANGE = (np.log(0.5), np.log(5.0))


def gf_initial(x_map, cov, n_ens, n_walk, seed, inflate=1.5):
    rng = np.random.default_rng(seed)
    L = np.linalg.cholesky(cov) * inflate
    return x_map + rng.standard_normal((n_ens, n_walk, x_map.size)) @ L.T


def ridge_initial(par, gf, gf_init, seed):
    """Walkers of a run without gauge fixing: the identifiable part from the gauge-fixed
    start, the gauge pressure uniform over the range the prior allows (over-dispersed along
    the orbit, where the posterior equals the prior)."""
    rng = np.random.default_rng(seed)
    out = np.empty(gf_init.shape[:2] + (par.ndim,))
    for idx in np.ndindex(gf_init.shape[:2]):
        u, B = gf.to_logkb(gf_init[idx])
        lo = B_RANGE[0] - B.min() + 0.02
        hi = B_RANGE[1] - B.max() - 0.02
        out[idx] = par.from_logkb(u, B + rng.uniform(lo, hi))
    return out


def _ess_per_s(dt, names, runtime):
    eps, ess = diag.ess_per_second(dt, names, runtime)
    return float(eps), {k: float(v) for k, v in ess.items()}


def _identifiable_vars(par):
    # derived variables carry an inv_ prefix when they clash with the sampled ones
    return [n if n not in par.names else f"inv_{n}" for n in par.identifiable_names] if par.kind != "gauge_fixed" \
        else list(par.names)


RUN_LABELS = {"gauge_fixed": "gauge-fixed", "logkb": "log K-B", "raw": "raw"}
N_STAGES = 8
MAX_WORKERS = 1024  # processes of the likelihood pool


class _Stages:
    """Prints one line per stage (with the wall time so far) and records each stage's wall
    and CPU seconds for ``report.json``'s ``timing``.  CPU is this process's plus that of
    the pool workers once they have ended (``RUSAGE_CHILDREN``): per stage it covers this
    process only, which with ``--workers 1`` is all of it."""

    def __init__(self):
        self.t0, self.c0 = time.perf_counter(), time.process_time()
        self.rows = []

    def __call__(self, k, text):
        self._close()
        print(f"{k}/{N_STAGES} {text}... [{time.perf_counter() - self.t0:.0f} s]", flush=True)
        self.rows.append({"stage": k, "text": text, "wall_s": -time.perf_counter(), "cpu_s": -time.process_time()})

    def _close(self):
        if self.rows and self.rows[-1]["wall_s"] < 0:
            self.rows[-1]["wall_s"] += time.perf_counter()
            self.rows[-1]["cpu_s"] += time.process_time()

    def report(self, children_cpu_s):
        self._close()
        return {"stages": self.rows, "wall_s": time.perf_counter() - self.t0,
                "cpu_s_this_process": time.process_time() - self.c0, "cpu_s_pool_workers": children_cpu_s,
                "note": "per-stage cpu_s is this process only; cpu_s_pool_workers is the workers' total"}


def _children_cpu_s():
    import resource

    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def _note(text):
    """One line on stderr: what a run's failures or short chains mean (instead of a warning
    per evaluation or per ensemble)."""
    print(f"vmcal demo: {text}", file=sys.stderr, flush=True)


def _pool(workers, posts, ds):
    """The worker processes, forked once this process has run every kind of evaluation they
    will make (a likelihood evaluation in each coordinate system, a summary simulation), so
    they inherit the compiled kernels instead of each loading or compiling them again."""
    if workers <= 1:
        return None
    import multiprocessing as mp

    K = np.asarray(ds.truth["K_A"])
    theta = posts["logkb"].param.from_logkb(np.log(K), K * np.asarray(ds.truth["A0"]))
    posts["logkb"].silenced()(theta)
    invariant_summaries(ds.tissue0, ds.frames, ds.groups)
    return mp.get_context("fork").Pool(workers)


def _failure_note(label, n_failed, n_total, what="likelihood evaluations", fate="counted as -inf"):
    return (f"{label} run: {n_failed:,} of {n_total:,} {what} ({100 * n_failed / max(n_total, 1):.2g}%) hit a "
            f"forward-model failure and {fate}: proposals the engine could not simulate (the mesh became "
            "invalid or the step size underflowed)")


def _tau_note(c):
    chk = c["chain_length"]
    return (f"its tau-based ESS is not reliable ({c['ess_tau_unreliable_because']}; longest autocorrelation time "
            f"{chk['tau_max']:.1f} steps over a chain of {chk['n_steps']} after burn-in), so the report gives arviz's "
            "walker-chain ESS for it")


def run_demo(out, *, quick=False, seed=0, workers=1, progress=True, shown=None):
    """Run the demonstration; returns the report dict (also written to out/report.json).
    ``shown`` is the folder that messages name (where ``out`` ends up, if the caller moves it)."""
    stage = _Stages()
    children0 = _children_cpu_s()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    budget = QUICK_BUDGET if quick else FULL_BUDGET
    cfg = dict(data.QUICK if quick else data.DEFAULT)
    stage(1, f"synthetic data ({cfg['n_cells']} cells, {len(cfg['times'])} frames)")
    ds = data.synthetic_dataset(**cfg)
    data.save_dataset(ds, out / "data.npz")
    like, pars, priors, posts = build_problem(ds, budget["rtol"])
    gf = pars["gauge_fixed"]
    truth_id = ds.truth_identifiable()
    pool = None
    report = {"config": {"quick": quick, "seed": seed, "workers": workers, "data": cfg, "budget": budget,
                         "n_vertices": ds.tissue0.n_vertices},
              "provenance": provenance(packages=("emcee", "arviz", "h5py", "xarray"))}
    failures = report["forward_model_failures"] = {
        "meaning": "evaluations whose forward run failed (the engine could not simulate the proposal: invalid "
                   "mesh or step-size underflow); each counted as log-likelihood -inf (emcee: a rejected "
                   "proposal; ABC: a rejected particle), over every worker"}
    try:
        # starting points: MAP + Laplace in gauge-fixed coordinates (from the prior centre)
        stage(2, "starting point: MAP and Laplace approximation in gauge-fixed coordinates")
        t0 = time.perf_counter()
        x0 = np.array([np.mean(LOGK_RANGE)] * ds.n_groups + [0.0] * (ds.n_groups - 1))
        post_map = posts["gauge_fixed"].silenced()  # serial: its own counters are the totals
        x_map = find_map(post_map, x0)
        cov = laplace_cov(post_map, x_map)
        report["map"] = {"theta": x_map.tolist(), "sd_laplace": np.sqrt(np.diag(cov)).tolist(),
                         "seconds": time.perf_counter() - t0}
        failures["map"] = {"n_evaluations": post_map.n_calls, "n_failed": post_map.n_failed}
        if post_map.n_failed:
            _note(_failure_note("MAP search", post_map.n_failed, post_map.n_calls, "posterior evaluations"))
        pool = _pool(workers, posts, ds)
        runs, dts = {}, {}
        for k, key in enumerate(("gauge_fixed", "logkb", "raw")):
            n_ens, n_walk, n_steps, burn = budget["gf" if key == "gauge_fixed" else key]
            stage(3 + k, f"emcee, {RUN_LABELS[key]} coordinates ({n_ens} ensembles x {n_walk} walkers x "
                         f"{n_steps} steps)")
            init = gf_initial(x_map, cov, n_ens, n_walk, seed + 10 + k)
            if key != "gauge_fixed":
                init = ridge_initial(pars[key], gf, init, seed + 20 + k)
            h5 = out / f"chains_{key}.h5"
            if h5.exists():
                h5.unlink()
            moves = [(emcee.moves.DEMove(), 0.8), (emcee.moves.DESnookerMove(), 0.2)]
            if key == "gauge_fixed":
                # only here is the posterior compact: its Laplace approximation is a proposal
                moves = [(mcmc.GaussianIndependenceMove(x_map, 1.5 ** 2 * cov), 0.8),
                         (emcee.moves.DEMove(), 0.2)]
            report.setdefault("moves", {})[key] = [f"{type(m).__name__}:{w}" for m, w in moves]
            runs[key] = mcmc.run_ensembles(posts[key], init, n_steps, seed=seed + k, backend=h5, pool=pool,
                                           progress=progress, moves=moves, names=pars[key].names,
                                           label=RUN_LABELS[key], warn_failures=False)
            failures[key] = {"n_evaluations": runs[key].n_evaluations, "n_failed": runs[key].n_failed}
            if key == "gauge_fixed":
                # the modeller's groups (log_likelihood, posterior_predictive, observed_data,
                # prior) for az.loo / az.plot_ppc; thinned to at most ~PREDICTIVE_DRAWS draws to
                # keep the file small and the forward runs few (every walker stays a chain)
                draws = n_ens * n_walk * (n_steps - burn)
                dts[key] = diag.to_datatree(runs[key], pars[key], burn=burn, thin=max(1, -(-draws // PREDICTIVE_DRAWS)),
                                            posterior=posts[key].silenced(), prior=priors[key], seed=seed)
            else:
                dts[key] = diag.to_datatree(runs[key], pars[key], burn=burn, prior=priors[key], seed=seed)
            diag.save_netcdf(dts[key], out / f"posterior_{key}.nc")
        # the along-orbit spread from a small start: one ensemble started in a tight ball at
        # the MAP's point of the ZPG slice, so its growth is the walk along the flat ridge
        # (the main run starts spread across the prior, which sets its spread from step 0)
        n_ens, n_walk, n_steps, _ = budget["logkb"]
        u_map, B_map = gf.to_logkb(x_map)
        centre = pars["logkb"].from_logkb(u_map, B_map)
        small = mcmc.run_ensembles(posts["logkb"], mcmc.initial_ball(centre, 0.01, 1, n_walk, seed + 30), n_steps,
                                   seed=seed + 31, pool=pool, progress=False,
                                   moves=[(emcee.moves.DEMove(), 0.8), (emcee.moves.DESnookerMove(), 0.2)],
                                   names=pars["logkb"].names, label="log K-B small start", warn_failures=False)
        failures["logkb_small_start"] = {"n_evaluations": small.n_evaluations, "n_failed": small.n_failed}
        stage(6, "diagnostics (R-hat, ESS, the ridge and its collapse), tables and figures")
        report.update(_mcmc_report(runs, dts, pars, priors, budget, truth_id, ds, out, small))
        for key, run in runs.items():
            notes = [run.failure_summary(RUN_LABELS[key])] if run.n_failed else []
            c = report["coordinate_systems"][key]
            if not c["ess_tau_reliable"]:
                notes.append(_tau_note(c) if notes else f"{RUN_LABELS[key]} run: {_tau_note(c)}")
            if notes:
                _note("; ".join(notes))
        n_part, n_gen, _ = budget["abc"]
        stage(7, f"ABC-SMC on gauge-invariant summaries (ESS {n_part} per generation, up to {n_gen} generations "
                 f"or {budget['abc'][2]:,} simulations; adaptive distance, local kernel)")
        gfc = report["coordinate_systems"]["gauge_fixed"]
        lkc = report["coordinate_systems"]["logkb"]
        emcee_cost = {"emcee_gauge_fixed_evals_per_ess": gfc["n_evals"] / min(gfc["ess"].values()),
                      "emcee_logkb_evals_per_ess": lkc["n_evals"] / min(lkc["ess"].values())}
        report.update(_abc_report(ds, pars, budget, seed, pool, progress, out, like, emcee_cost))
        failures["abc"] = {"n_evaluations": report["abc"]["n_sims"], "n_failed": report["abc"]["n_failed"]}
        notes = []
        if report["abc"]["n_failed"]:
            notes.append(_failure_note("ABC", report["abc"]["n_failed"], report["abc"]["n_sims"], "simulations",
                                       "counted as rejected (distance inf)"))
        if report["abc"]["stopped_early"]:
            notes.append(("it " if notes else "ABC run: ") + report["abc"]["stop_reason"])
        if notes:
            _note("; ".join(notes))
        stage(8, "synthetic likelihood and likelihood slices")
        report["synthetic_likelihood"] = _sl_report(ds, budget, seed)
        report["likelihood_slices"] = _slices(posts["logkb"], ds, out)
    finally:
        if pool is not None:
            pool.close()
            pool.join()
    report["timing"] = stage.report(_children_cpu_s() - children0)
    report["runtime_s"] = report["timing"]["wall_s"]
    write_json(out / "report.json", report)
    _print_report(report, Path(shown) if shown is not None else out)
    return report


def _mcmc_report(runs, dts, pars, priors, budget, truth_id, ds, out, small=None):
    gf = pars["gauge_fixed"]
    lk = pars["logkb"]
    rep = {}
    burn = {k: budget["gf" if k == "gauge_fixed" else k][3] for k in runs}
    # (c) convergence and speed in each coordinate system
    ess_ps = {}
    for key, run in runs.items():
        _, ess_az = _ess_per_s(dts[key], _identifiable_vars(pars[key]), run.runtime_s)
        ess, tau, tau_ens = diag.ess_tau(run, pars[key], burn=burn[key], per_ensemble=True)
        rh, _ = diag.convergence(dts[key])
        n_draws = int(dts[key]["posterior"].sizes["chain"] * dts[key]["posterior"].sizes["draw"])
        chain_check = diag.chain_length_check(_check_taus(run, key, tau_ens, burn[key]), run.n_steps - burn[key])
        id_vars = _identifiable_vars(pars[key])
        reliable, why = diag.tau_reliability(chain_check, {v: rh[v] for v in id_vars})
        # the ESS the report stands by: tau's where it is reliable, else arviz's walker-chain one
        used = dict(zip(pars[key].identifiable_names, ess.tolist() if reliable else [ess_az[v] for v in id_vars]))
        ess_ps[key] = {"ess_per_s_min": float(min(used.values()) / run.runtime_s),
                       "ess": used, "ess_from": "tau" if reliable else "arviz",
                       "ess_tau_reliable": reliable, "ess_tau_unreliable_because": why,
                       "ess_tau": dict(zip(pars[key].identifiable_names, ess.tolist())),
                       "tau_steps": tau.tolist(), "ess_bulk_arviz": ess_az, "runtime_s": run.runtime_s,
                       "ess_method": "arviz: every walker a chain, draw = step (DataTree attrs ess_method); "
                                     "ess_tau: n_ensembles n_walkers n_steps / tau (emcee); ess: ess_tau where "
                                     "it is reliable (ess_tau_reliable), else arviz's",
                       "n_draws_datatree": n_draws,
                       "ess_arviz_over_tau": {n: ess_az[v] / e for n, v, e in
                                              zip(pars[key].identifiable_names, _identifiable_vars(pars[key]),
                                                  ess.tolist())},
                       "rhat_walkers": rh,
                       "rhat": diag.rhat_between_ensembles(run, pars[key], burn=burn[key]),
                       "acceptance": run.acceptance.tolist(),
                       "n_evals": int(run.chains.shape[0] * run.chains.shape[1] * run.chains.shape[2]),
                       "n_failed": run.n_failed,
                       "chain_length": chain_check}
        table = diag.summary_table(dts[key])
        write_text(out / f"summary_{key}.txt", table.to_string())
        table.to_csv(out / f"summary_{key}.csv")
    rep["ess_per_second"] = {k: v["ess_per_s_min"] for k, v in ess_ps.items()}
    rep["coordinate_systems"] = ess_ps
    # R-hat between the independent ensembles (the walkers of one ensemble are not
    # independent chains; their R-hat is in rhat_walkers)
    rep["rhat_max"] = max(ess_ps["gauge_fixed"]["rhat"].values())
    rep["rhat_walkers_max"] = max(v for k, v in ess_ps["gauge_fixed"]["rhat_walkers"].items() if k in gf.names)
    rep["ess_min"] = min(ess_ps["gauge_fixed"]["ess"].values())
    gf_samples = runs["gauge_fixed"].flat(burn["gauge_fixed"])
    inside, lo, hi = diag.interval_contains(gf_samples, truth_id)
    # each marginal 95% interval misses the truth 5% of the time, so with d parameters "all
    # inside" fails for 1 - 0.95^d of data sets even when the posterior is exactly calibrated
    # (14% for d = 3; the SBC test checks calibration): the 95% claim is the joint region
    rep["truth_in_95ci_marginal"] = bool(np.all(inside))
    rep["truth_mahalanobis2"], rep["truth_in_95ci"] = _in_joint_region(gf_samples, truth_id, 0.95)
    rep["truth_intervals"] = {n: {"truth": float(t), "lo": float(a), "hi": float(b), "inside": bool(i)}
                              for n, t, a, b, i in zip(gf.names, truth_id, lo, hi, inside)}
    # (a) the ridge, (b) its collapse
    lk_samples = runs["logkb"].flat(burn["logkb"])
    along, across = diag.orbit_spread(lk, lk_samples)
    regauged = regauge.regauge_samples(lk, lk_samples, gauge="zpg", ref_areas=ds.tissue0.areas())
    after = diag.total_spread(lk, regauged)
    direct = diag.total_spread(gf, gf_samples)
    rep["ridge_spread_ratio"] = along / across
    rep["collapse_ratio"] = along / after
    rep["collapse_ratio_vs_gauge_fixed_run"] = along / direct
    steps, growth = diag.spread_growth(runs["logkb"], lk, burn=0)
    small_growth = None if small is None else diag.spread_growth(small, lk, burn=0, n_points=8)
    raw_samples = runs["raw"].flat(burn["raw"])
    rep["gauge_diagnostics"] = {
        "spread_along_orbit": along, "spread_across_orbit": across, "spread_after_regauge": after,
        "spread_gauge_fixed_run": direct,
        "spread_growth": {"steps": steps.tolist(), "along": growth.tolist(),
                          "small_start": None if small_growth is None else
                          {"steps": small_growth[0].tolist(), "along": small_growth[1].tolist(),
                           "start_sd": 0.01}},
        "fraction_at_prior_bound": {"logkb": priors["logkb"].at_bound_fraction(lk_samples),
                                    "gauge_fixed": priors["gauge_fixed"].at_bound_fraction(gf_samples)},
        "posterior_to_prior_width_along_orbit": diag.prior_width_ratio(lk, lk_samples, priors["logkb"]),
        "raw_ridge_spread_ratio": float(np.divide(*diag.orbit_spread(pars["raw"], raw_samples))),
        "rhat_gauge_pressure_logkb": ess_ps["logkb"]["rhat_walkers"].get("P_g"),
        "autocorr_time_logkb": runs["logkb"].autocorr_time(burn["logkb"]).mean(axis=0).tolist(),
    }
    _figures(runs, pars, lk_samples, regauged, gf_samples, truth_id, ds, burn, steps, growth, out,
             small_growth)
    return rep


def _check_taus(run, key, tau_identifiable, burn):
    """The autocorrelation times emcee's 50-tau rule applies to, per ensemble as emcee
    checks them: those of the identifiable quantities (the ESS above) and, without gauge
    fixing, of the sampled parameters too (the gauge direction mixes slowest)."""
    if key == "gauge_fixed":
        return tau_identifiable
    with np.errstate(invalid="ignore", divide="ignore"):  # a walker that never moved: nan, skipped
        return np.concatenate([np.ravel(tau_identifiable), np.ravel(run.autocorr_time(burn))])


def _in_joint_region(samples, truth, level):
    """Is the truth inside the posterior's joint ``level`` credible ellipsoid (Gaussian
    approximation: squared Mahalanobis distance below the chi-square quantile)?"""
    from scipy.stats import chi2

    mean = samples.mean(axis=0)
    cov = np.cov(samples, rowvar=False)
    d = np.asarray(truth, dtype=float) - mean
    m2 = float(d @ np.linalg.solve(cov, d))
    return m2, bool(m2 <= chi2.ppf(level, samples.shape[1]))


def _figures(runs, pars, lk_samples, regauged, gf_samples, truth_id, ds, burn, steps, growth, out,
             small_growth=None):
    lk, gf = pars["logkb"], pars["gauge_fixed"]
    K = np.asarray(ds.truth["K_A"])
    A0 = np.asarray(ds.truth["A0"])
    truth_lk = np.concatenate([np.log(K), K * A0])
    fig = diag.pair_plot(lk_samples, lk.names, truth=truth_lk, title="(a) no gauge fixing: log K_A, B")
    savefig(fig, out / "pair_before_regauge.png", dpi=100)
    _, reg_gf = regauge.to_gauge_fixed(lk, regauged, gauge="zpg", ref_areas=ds.tissue0.areas())
    fig = diag.pair_plot(reg_gf, gf.names, truth=truth_id, title="(b) the same samples re-gauged (ZPG)", color="C3")
    savefig(fig, out / "pair_after_regauge.png", dpi=100)
    fig = diag.pair_plot(gf_samples, gf.names, truth=truth_id, title="(c) sampled in gauge-fixed coordinates",
                         color="C2")
    savefig(fig, out / "pair_gauge_fixed.png", dpi=100)
    for key in ("logkb", "gauge_fixed"):
        fig = diag.trace_plot(runs[key], pars[key].names, burn=burn[key], title=f"traces: {key}")
        savefig(fig, out / f"trace_{key}.png", dpi=100)
    raw = pars["raw"]
    before = lk.many(lambda th: raw.from_logkb(*lk.to_logkb(th)), lk_samples)
    after = lk.many(lambda th: raw.from_logkb(*lk.to_logkb(th)), regauged)
    fig = diag.figure(figsize=(11, 4.5))
    axes = fig.subplots(1, 2)
    u_z, B_z = gf.to_logkb(truth_id)  # the truth's orbit meets the ZPG slice here
    diag.ridge_plot(before, after, K, A0, ax=axes[0], zpg_point=B_z / np.exp(u_z))
    axes[0].set_title("the ridge on the (A0_0, A0_1) plane")
    axes[1].plot(steps, growth, "o-", label="started across the prior (main run)")
    if small_growth is not None:
        s_steps, s_growth = small_growth
        axes[1].plot(s_steps, s_growth, "s-", color="C3", label="started in a ball of sd 0.01")
        ref = s_growth[0] * np.sqrt(s_steps / s_steps[0])
        axes[1].plot(s_steps, ref, "k:", lw=1, label="random walk, ~ sqrt(steps)")
        axes[1].set_yscale("log")
        axes[1].set_xscale("log")
    axes[1].set_xlabel("chain length (steps)")
    axes[1].set_ylabel("spread along the orbit (sd of <B>)")
    axes[1].set_title("along-orbit spread vs chain length")
    axes[1].legend(fontsize=8)
    fig.tight_layout()
    savefig(fig, out / "ridge_A0_plane.png", dpi=100)


def _abc_truth_summaries(sim, ds, lk, n, seed):
    """Summaries of ``n`` simulations at the truth (fresh noise each): their distance to the
    data is the floor that ABC's epsilon can reach."""
    K = np.asarray(ds.truth["K_A"])
    theta = lk.from_logkb(np.log(K), K * np.asarray(ds.truth["A0"]))
    return [sim((theta, int(s))) for s in np.random.default_rng(seed).integers(0, 2**63 - 1, n)]


def _median_distance(summaries, obs, scale):
    d = abcmod._distances(summaries, obs, scale)
    return float(np.median(d[np.isfinite(d)]))


def _abc_report(ds, pars, budget, seed, pool, progress, out, like, emcee_cost=None):
    lk = pars["logkb"]
    G = ds.n_groups
    prior = params.Prior(lk, [params.Uniform(*ABC_LOGK_RANGE)] * G + [params.Uniform(*B_RANGE)] * G)
    model = like.model
    sim = abcmod.SummarySimulator(lk, model, ds.sigma, ds.groups)
    obs = invariant_summaries(ds.tissue0, ds.frames, ds.groups)
    n_part, n_gen, max_sims = budget["abc"]
    # stop once epsilon is down to the median distance of simulations at the truth (in each
    # generation's distance scale); the ratio reported is measured on a second, independent
    # set of simulations at the truth, so it is not 1 by construction
    at_truth = _abc_truth_summaries(sim, ds, lk, 20, seed + 101)
    res = abcmod.abc_smc(sim, prior, obs, n_particles=n_part, n_generations=n_gen, seed=seed + 100, pool=pool,
                         progress=progress, max_sims=max_sims, min_acceptance=0.003, warn=False, kernel="olcm",
                         adaptive_population=True, max_particles=4 * n_part,
                         eps_target=lambda scale: _median_distance(at_truth, obs, scale))
    truth_scale = _median_distance(_abc_truth_summaries(sim, ds, lk, 50, seed + 102), obs, res.scale)
    draws = res.resample(4000, seed=seed)
    along, across = diag.orbit_spread(lk, draws)
    reg = regauge.regauge_samples(lk, draws, gauge="zpg", ref_areas=ds.tissue0.areas(), tissue=ds.tissue0)
    after = diag.total_spread(lk, reg)
    dt = diag.abc_to_datatree(res, lk, seed=seed)
    diag.save_netcdf(dt, out / "posterior_abc.nc")
    K = np.asarray(ds.truth["K_A"])
    B_true = K * np.asarray(ds.truth["A0"])
    gf = pars["gauge_fixed"]
    u_z, B_z = gf.to_logkb(ds.truth_identifiable())
    fig = diag.figure(figsize=(5.5, 5))
    ax = fig.subplots()
    B = np.array([lk.to_logkb(t)[1] for t in draws])
    Br = np.array([lk.to_logkb(t)[1] for t in reg])
    ax.plot(B[:, 0], B[:, 1], ".", ms=2, alpha=0.4, label="ABC-SMC, no gauge fixing")
    ax.plot(Br[:, 0], Br[:, 1], ".", ms=2, alpha=0.4, color="C3", label="re-gauged (ZPG)")
    P = np.linspace(B_RANGE[0] - B_true.min(), B_RANGE[1] - B_true.max(), 20)
    ax.plot(B_true[0] + P, B_true[1] + P, "k--", lw=1, label="gauge orbit of the truth")
    ax.plot(B_true[0], B_true[1], "k*", ms=10, label="truth")
    ax.plot(B_z[0], B_z[1], "D", mfc="none", mec="C2", ms=9, mew=2, label="truth in the ZPG")
    ax.set_xlabel("B_0 = K_A A0 (type 0)")
    ax.set_ylabel("B_1 = K_A A0 (type 1)")
    ax.legend(fontsize=7)
    ax.set_title(f"(d) ABC-SMC: ridge {along / across:.0f}, final eps / truth-scale "
                 f"{res.epsilons[-1] / truth_scale:.1f}", fontsize=9)
    fig.tight_layout()
    savefig(fig, out / "abc_ridge.png", dpi=100)
    rep = {"ridge_spread_ratio": along / across, "collapse_ratio": along / after,
           "epsilons": res.epsilons, "ess": res.ess, "acceptance": res.acceptance, "n_sims": res.n_sims,
           "n_failed": res.n_failed, "runtime_s": res.runtime_s,
           "n_sims_per_generation": res.n_sims_per_generation,
           "adaptive_scale": True, "kernel": res.kernel, "adaptive_population": True,
           "n_particles": res.n_particles, "eps_targets": res.eps_targets,
           "truth_distance_median": truth_scale,
           "final_epsilon_over_truth_distance": res.epsilons[-1] / truth_scale,
           "truth_distance_note": "median distance to the data of 50 simulations at the truth, with the final "
                                  "distance scale; the run's stopping target used 20 other ones",
           "reached_eps_target": res.reached_eps_target,
           "stopped_early": res.stopped_early, "stop_reason": res.stop_reason,
           "n_generations_done": res.n_generations_done,
           "ess_final": res.ess[-1], "sims_per_ess": res.n_sims / res.ess[-1]}
    if emcee_cost is not None:
        rep["cost_vs_emcee"] = {"abc_sims_per_ess": res.n_sims / res.ess[-1], **emcee_cost,
                                "note": "forward runs per effective draw; ABC's effective draws are of an "
                                        "approximate posterior (epsilon > 0), emcee's of the exact one"}
    return {"abc": rep}


def _sl_report(ds, budget, seed):
    model = RelaxationModel(ds.tissue0, ds.times, rtol=budget["rtol"])
    sl = likelihood.SyntheticLikelihood(model, ds.frames, ds.sigma, ds.groups, seed=seed)
    K = np.asarray(ds.truth["K_A"])[ds.groups]
    A0 = np.asarray(ds.truth["A0"])[ds.groups]
    n, sd, table = likelihood.choose_n_rep(sl, K, A0, n_trials=budget["sl_trials"], seed=seed)
    return {"n_rep": n, "loglike_sd": sd, "tried": table}


def _slices(post, ds, out):
    """Log-likelihood slices through the truth: along the orbit (flat to the integrator's
    round-off) and across it."""
    K = np.asarray(ds.truth["K_A"])
    ref = post.param.from_logkb(np.log(K), K * np.asarray(ds.truth["A0"]))
    sl = diag.likelihood_slices(post, ref, along=(-1.5, 1.5), across=(-0.1, 0.1), n=7)
    dev = float(np.max(np.abs(sl["ll_along"] - sl["ll_along"][len(sl["ll_along"]) // 2])))
    fig = diag.figure(figsize=(9, 3.5))
    axes = fig.subplots(1, 2)
    axes[0].plot(sl["s_along"], sl["ll_along"] - sl["ll_along"].max(), "o-")
    axes[0].set_title(f"along <B> (the orbit): flat to round-off\nmax |log L - log L(truth)| = {dev:.1e}", fontsize=9)
    axes[0].set_ylim(-1, 1)
    axes[1].plot(sl["s_across"], sl["ll_across"] - sl["ll_across"].max(), "o-", color="C3")
    axes[1].axvline(0.0, color="k", lw=1, ls=":")
    axes[1].set_title("across it (contrast of B), centred at the truth", fontsize=9)
    for ax in axes:
        ax.set_xlabel("shift from the truth")
        ax.set_ylabel("log-likelihood - max")
    fig.tight_layout()
    savefig(fig, out / "likelihood_slices.png", dpi=100)
    return {"range_along": float(np.ptp(sl["ll_along"])), "range_across": float(np.ptp(sl["ll_across"])),
            "max_deviation_along_from_truth": dev, "centre": "truth",
            **{k: v.tolist() for k, v in sl.items()}}


def _print_report(r, out):
    eps = r["ess_per_second"]
    print(f"vmcal demo ({'quick' if r['config']['quick'] else 'full'}): {r['runtime_s']:.1f} s")
    print(f"  ridge: spread along/across the orbit = {r['ridge_spread_ratio']:.1f}; collapse after re-gauging = "
          f"{r['collapse_ratio']:.1f}")
    print(f"  gauge-fixed: R-hat max = {r['rhat_max']:.4f}, ESS min = {r['ess_min']:.0f}, truth in the joint 95% region: "
          f"{r['truth_in_95ci']} (every marginal 95% interval: {r['truth_in_95ci_marginal']})")
    print("  ESS/s (identifiable quantities): " + ", ".join(f"{k} {v:.2f}" for k, v in eps.items()))
    a = r["abc"]
    print(f"  ABC-SMC: ridge {a['ridge_spread_ratio']:.1f}, collapse {a['collapse_ratio']:.1f}; final epsilon "
          f"{a['final_epsilon_over_truth_distance']:.1f} x the distance of simulations at the truth; "
          f"{a['sims_per_ess']:.0f} simulations per effective draw (emcee gauge-fixed: "
          f"{a.get('cost_vs_emcee', {}).get('emcee_gauge_fixed_evals_per_ess', float('nan')):.0f} evaluations)")
    print(f"  wrote {out / 'report.json'} and figures")


def run(args):
    # every argument checked before any work (a bad seed used to fail after the first stage)
    workers = args.workers if args.workers is not None else (1 if args.quick else 2)
    validate.integer("--workers", workers, minimum=1, maximum=MAX_WORKERS)
    validate.integer("--seed", args.seed, minimum=0, maximum=2**32 - 1)
    from vmenv.cli import OutputDir

    # a non-empty folder only with --overwrite, and then swapped in whole at the end
    with OutputDir(args.out, overwrite=args.overwrite, command="vmcal demo",
                   expected=("data.npz", "chains_*.h5", "chains_*.h5.lock", "posterior_*.nc", "summary_*.txt",
                             "summary_*.csv", "*.png", "report.json")) as outdir:
        run_demo(outdir.path, quick=args.quick, seed=args.seed, workers=workers, progress=not args.no_progress,
                 shown=outdir.target)
    return 0
