"""Issue 16: calibration a statistician can trust.

Diagnostics that match the ensemble sampler, gauge fixing refused where the symmetry breaks,
data sets that lose nothing, readers that never stop a run, failures that are counted, and
Jacobians checked by sampling a known density through each transform.
"""

import dataclasses
import multiprocessing as mp
import time
import warnings

import numpy as np
import pytest

import vmenv
from calibration import abc as abcmod
from calibration import data, diagnostics as diag, likelihood, mcmc, params, problem, regauge
from calibration.forward import RelaxationModel, invariant_summaries
from vmenv.data.io import tissue_arrays
from vmenv.gauge import GaugeSymmetryBroken


@pytest.fixture(scope="module")
def quick_ds():
    return data.synthetic_dataset(**data.QUICK)


@pytest.fixture(scope="module")
def free_ds():
    t0 = data.free_border_tissue(12, 2, seed=3, line_tension=0.1)
    return data.synthetic_dataset(K_A=(1.0, 2.0), A0=(0.9, 1.2), times=(0.25, 0.5), sigma=0.002, seed=3,
                                  n_types=2, tissue=t0)


# -- 1. diagnostics that match the sampler ----------------------------------------------------

def _small_run(quick_ds, n_steps=120):
    like, pars, priors, posts = problem.build_problem(quick_ds, 1e-4)
    gf = pars["gauge_fixed"]
    x0 = quick_ds.truth_identifiable()
    init = mcmc.initial_ball(x0, 0.02, 2, 8, 1)
    run = mcmc.run_ensembles(posts["gauge_fixed"], init, n_steps, seed=1, progress=False)
    return run, gf, posts["gauge_fixed"], priors["gauge_fixed"]


def test_datatree_keeps_walkers_and_has_the_modeller_groups(quick_ds):
    import arviz as az

    run, gf, post, prior = _small_run(quick_ds)
    dt = diag.to_datatree(run, gf, burn=20, posterior=post, prior=prior, n_prior=100)
    n_ens, n_steps, n_walk, _ = run.chains.shape
    assert dt["posterior"]["logK_0"].shape == (n_ens * n_walk, n_steps - 20)
    for g in ("posterior", "sample_stats", "log_likelihood", "posterior_predictive", "observed_data", "prior"):
        assert g in dt.children, g
    assert set(dt["sample_stats"].data_vars) >= {"lp", "accepted"}
    assert dt["log_likelihood"]["positions"].shape == (n_ens * n_walk, n_steps - 20) + quick_ds.frames.shape
    # the pointwise log-likelihood sums to the likelihood of the draw
    th = run.chains[0, 20, 0]
    assert abs(float(dt["log_likelihood"]["positions"][0, 0].sum()) - post.log_likelihood(th)) < 1e-8
    np.testing.assert_array_equal(dt["posterior"]["ensemble"].values, np.repeat(np.arange(n_ens), n_walk))
    ess = az.ess(dt, var_names=gf.names)
    n_draws = n_ens * n_walk * (n_steps - 20)
    for k in gf.names:
        assert float(ess[k]) <= n_draws
    assert "walker" in dt.attrs["ess_method"]
    loo = az.loo(dt)
    assert np.isfinite(loo.elpd)


def test_abc_result_converts_to_datatree(quick_ds):
    lk = params.LogKB(quick_ds.groups)
    prior = params.Prior(lk, [params.Uniform(np.log(0.5), np.log(5))] * 2 + [params.Uniform(-4, 8)] * 2)
    sim = abcmod.SummarySimulator(lk, RelaxationModel(quick_ds.tissue0, quick_ds.times, rtol=1e-4), quick_ds.sigma,
                                  quick_ds.groups)
    obs = invariant_summaries(quick_ds.tissue0, quick_ds.frames, quick_ds.groups)
    res = abcmod.abc_smc(sim, prior, obs, n_particles=20, n_generations=1, seed=1, progress=False)
    dt = diag.abc_to_datatree(res, lk)
    assert dt["posterior"]["logK_0"].shape == (1, 20)
    assert "P_g" in dt["posterior"]
    assert dt["particles"]["weight"].shape == (20,)
    assert dt.attrs["stopped_early"] == 0


# -- 2. gauge fixing refused where the symmetry breaks ----------------------------------------

@pytest.mark.parametrize("line_tension", [0.0, 0.1])
def test_free_border_refuses_every_gauge_fixing_path(line_tension):
    t = data.free_border_tissue(12, 2, seed=3, line_tension=line_tension)
    g = t.cell_types
    match = "free border" + (" with an external line tension" if line_tension else "")
    with pytest.raises(GaugeSymmetryBroken, match=match):
        vmenv.integrate(t, 0.1, gauge="zpg")
    with pytest.raises(ValueError, match="RawParams or LogKB"):
        vmenv.integrate(t, 0.1, gauge=1.0)
    with pytest.raises(ValueError, match=match):
        params.GaugeFixed(g, gauge="zpg", tissue=t)
    with pytest.raises(ValueError, match=match):
        params.GaugeFixed(g, gauge=0.0, tissue=t)
    with pytest.raises(ValueError, match=match):
        RelaxationModel(t, [0.1], gauge="zpg")
    # a GaugeFixed built without the tissue is caught by the posterior / simulators
    gf = params.GaugeFixed(g, gauge="zpg", ref_areas=t.areas())
    model = RelaxationModel(t, [0.1])
    like = likelihood.GaussianLikelihood(model, model.run(t.K_A, t.A0)[None][0], 0.01)
    prior = params.Prior(gf, [params.Uniform(-1, 1)] * 2 + [params.Uniform(-3, 3)])
    with pytest.raises(ValueError, match=match):
        likelihood.Posterior(gf, prior, like)
    with pytest.raises(ValueError, match=match):
        abcmod.SummarySimulator(gf, model, 0.01, g)
    lk = params.LogKB(g)
    with pytest.raises(ValueError, match=match):
        regauge.regauge_samples(lk, np.zeros((3, 4)), gauge="zpg", tissue=t)
    # the raw and log-K-B coordinates are fine
    likelihood.Posterior(lk, params.Prior(lk, [params.Uniform(-1, 1)] * 2 + [params.Uniform(-3, 3)] * 2), like)
    vmenv.integrate(t, 0.1)


def test_planar_sphere_refuses_zpg_and_exact_sphere_accepts():
    from vmenv.tissue.sphere import spherical_voronoi

    t = spherical_voronoi(30, 2.0, seed=2, lloyd=1, p0=3.5)
    assert t.area_method == "planar" and t.pressure_force == "gradient"
    with pytest.raises(GaugeSymmetryBroken, match="planar approximation"):
        vmenv.integrate(t, 0.05, gauge="zpg")
    q = spherical_voronoi(30, 2.0, seed=2, lloyd=1, p0=3.5, pressure_force="quasi_spherical")
    vmenv.integrate(q, 0.05, gauge="zpg")


def test_periodic_and_fixed_borders_accept_gauge_fixing(quick_ds):
    params.GaugeFixed(quick_ds.groups, gauge="zpg", tissue=quick_ds.tissue0)
    t = quick_ds.tissue0
    vmenv.integrate(t, 0.05, gauge="zpg")


# -- 3. nothing lost ----------------------------------------------------------------------------

def _tissue_fields(t):
    """Every field the Tissue declares (its constructor's parameters), via tissue_arrays."""
    return tissue_arrays(t)


def test_dataset_roundtrip_keeps_every_tissue_field(free_ds, tmp_path):
    import inspect

    ds = free_ds
    assert ds.tissue0.border == "free" and ds.tissue0.has_line_tension
    path = data.save_dataset(ds, tmp_path / "free.npz")
    back = data.load_dataset(path)
    a, b = _tissue_fields(ds.tissue0), _tissue_fields(back.tissue0)
    assert set(a) == set(b)
    for k in a:
        np.testing.assert_array_equal(np.asarray(a[k]), np.asarray(b[k]), err_msg=k)
    # every constructor parameter of Tissue is one of those fields (a new field cannot be forgotten)
    declared = {p for p in inspect.signature(vmenv.Tissue).parameters if not p.startswith("_")}
    stored = set(a) | {"cells"}  # cells = cell_ptr + cell_vertices
    aliases = {"cells": "cell_ptr"}
    for p in declared:
        if p in ("border_velocity",) and ds.tissue0.border_velocity is None:
            continue
        assert p in stored or aliases.get(p) in stored, f"Tissue field {p!r} is not saved"
    # identical log-likelihood at the truth
    K = np.asarray(ds.truth["K_A"])[ds.groups]
    A0 = np.asarray(ds.truth["A0"])[ds.groups]
    l1 = likelihood.GaussianLikelihood.from_dataset(ds)(K, A0)
    l2 = likelihood.GaussianLikelihood.from_dataset(back)(K, A0)
    assert l1 == l2
    np.testing.assert_array_equal(ds.frames, back.frames)
    # no temporary files are left behind (atomic write)
    assert [p.name for p in tmp_path.iterdir()] == ["free.npz"]


def test_dataset_roundtrip_driven_border_gamma_types(tmp_path):
    t = data.free_border_tissue(12, 2, seed=5)
    nb = t.border_vertices.size
    t = t.replace(border="driven", border_velocity=np.full((nb, 2), 0.01), gamma=2.5)
    ds = data.synthetic_dataset(times=(0.2,), sigma=0.001, seed=5, tissue=t)
    back = data.load_dataset(data.save_dataset(ds, tmp_path / "d.npz"))
    a, b = tissue_arrays(ds.tissue0), tissue_arrays(back.tissue0)
    for k in a:
        np.testing.assert_array_equal(np.asarray(a[k]), np.asarray(b[k]), err_msg=k)
    assert back.tissue0.gamma == 2.5 and back.tissue0.border == "driven"


def _sample_in_child(path, n_steps, q):
    try:
        ds = data.synthetic_dataset(**data.QUICK)
        like, pars, priors, posts = problem.build_problem(ds, 1e-4)
        init = mcmc.initial_ball(ds.truth_identifiable(), 0.02, 1, 8, 1)
        run = mcmc.run_ensembles(posts["gauge_fixed"], init, n_steps, seed=1, backend=path, progress=False)
        q.put(("ok", run.n_steps))
    except BaseException as exc:  # noqa: BLE001 - report anything to the parent
        q.put(("error", repr(exc)))


def test_concurrent_reader_does_not_stop_a_run(tmp_path):
    path = tmp_path / "run.h5"
    ctx = mp.get_context("spawn")
    q = ctx.Queue()
    n_steps = 300
    p = ctx.Process(target=_sample_in_child, args=(path, n_steps, q))
    p.start()
    reads, t_end = 0, time.monotonic() + 240
    try:
        while p.is_alive() and time.monotonic() < t_end:
            if path.exists():
                try:
                    r = mcmc.load_run(path)
                    reads += r.n_steps > 0
                except (OSError, ValueError, KeyError):
                    pass  # the file is being created
                # a plain reader holding the file open, as a user's h5py session would
                import h5py

                try:
                    with h5py.File(path, "r", locking=False) as f:
                        list(f)
                        time.sleep(0.02)
                except OSError:
                    pass  # caught the writer mid-step: a reader retries, the writer carries on
            time.sleep(0.01)
        p.join(timeout=240)
    finally:
        if p.is_alive():
            p.kill()
    status, value = q.get(timeout=10)
    assert status == "ok", value
    assert value == n_steps
    assert reads > 0
    assert mcmc.load_run(path).n_steps == n_steps


# -- 4. nothing silent ----------------------------------------------------------------------------

def test_raw_negative_stiffness_is_outside_support_not_an_exception(quick_ds):
    like = likelihood.GaussianLikelihood.from_dataset(quick_ds, rtol=1e-4)
    raw = params.RawParams(quick_ds.groups)
    prior = params.Prior(raw, [params.Normal(1.0, 2.0)] * 2 + [params.Uniform(-4, 8)] * 2)
    post = likelihood.Posterior(raw, prior, like)
    assert post((-0.5, 3.0, 0.8, 1.3)) == (-np.inf, 0.0)
    assert post.log_likelihood((-0.5, 3.0, 0.8, 1.3)) == -np.inf


def test_log_likelihood_counts_failures(quick_ds):
    class Failing:
        model = likelihood.GaussianLikelihood.from_dataset(quick_ds).model

        def __call__(self, K, A0):
            raise vmenv.SimulationError("boom")

    lk = params.LogKB(quick_ds.groups)
    prior = params.Prior(lk, [params.Uniform(-1, 2)] * 2 + [params.Uniform(-4, 8)] * 2)
    post = likelihood.Posterior(lk, prior, Failing(), warn=False)
    assert post.log_likelihood(np.array([0.0, 1.0, 0.8, 3.9])) == -np.inf
    assert post.n_failed == 1
    post.warn = True
    with pytest.warns(likelihood.ForwardModelWarning, match="forward model failed"):
        post.log_likelihood(np.array([0.0, 1.0, 0.8, 3.9]))
    # initial_from_prior tells failures apart from the prior support
    with pytest.raises(ValueError, match=r"0 were outside the support .* 40 hit a forward-model failure"):
        mcmc.initial_from_prior(prior, 1, 8, 0, posterior=post, max_draws=40)


def test_initial_from_prior_replaces_bad_draws(quick_ds):
    like, pars, priors, posts = problem.build_problem(quick_ds, 1e-4)
    x, stats = mcmc.initial_from_prior(priors["logkb"], 1, 8, 0, posterior=posts["logkb"])
    assert x.shape == (1, 8, 4)
    assert stats["n_draws"] == 8 + stats["outside_support"] + stats["forward_failed"]
    assert all(np.isfinite(posts["logkb"].log_prob(th)) for th in x[0])


def test_abc_with_an_always_failing_simulator_says_so(quick_ds):
    lk = params.LogKB(quick_ds.groups)
    prior = params.Prior(lk, [params.Uniform(-1, 1)] * 2 + [params.Uniform(-4, 8)] * 2)
    obs = np.ones(6)
    with pytest.raises(RuntimeError, match="every simulation .* failed"):
        abcmod.abc_smc(lambda task: None, prior, obs, n_particles=10, n_generations=2, seed=0, progress=False)
    with pytest.raises(RuntimeError, match="every simulation .* failed"):
        abcmod.abc_rejection(lambda task: None, prior, obs, n_sims=10, seed=0, progress=False)


def test_abc_smc_early_stop_is_recorded_and_warned_once(quick_ds):
    lk = params.LogKB(quick_ds.groups)
    prior = params.Prior(lk, [params.Uniform(-1, 1)] * 2 + [params.Uniform(-4, 8)] * 2)
    rng = np.random.default_rng(0)

    def sim(task):
        theta, seed = task
        # a distance that cannot shrink: pure noise, so acceptance collapses
        return np.random.default_rng(seed).normal(size=3)

    with pytest.warns(abcmod.ABCEarlyStopWarning) as rec:
        res = abcmod.abc_smc(sim, prior, np.zeros(3), n_particles=20, n_generations=30, alpha=0.3,
                             min_acceptance=0.2, seed=1, progress=False)
    assert len([w for w in rec if issubclass(w.category, abcmod.ABCEarlyStopWarning)]) == 1
    assert res.stopped_early
    assert res.n_generations_done < 30
    assert "acceptance" in res.stop_reason
    del rng


# -- 5. Jacobians checked by sampling a known density through the transform --------------------

def _weighted_moments(samples, logw):
    w = np.exp(logw - logw.max())
    w /= w.sum()
    m = w @ samples
    sd = np.sqrt(w @ (samples - m) ** 2)
    return m, sd, 1.0 / np.sum(w * w)


def _importance_check(param, prior, direct_theta, rng, n=60_000):
    """Moments of theta under ``prior.logpdf`` (importance sampling from a wide Gaussian in
    theta) against moments of direct draws mapped through the transform."""
    mu, sd = direct_theta.mean(axis=0), direct_theta.std(axis=0)
    prop = mu + 2.0 * sd * rng.standard_normal((n, mu.size))
    logq = -0.5 * np.sum(((prop - mu) / (2.0 * sd)) ** 2, axis=1)
    logp = np.array([prior.logpdf(th) if param.in_domain(th) else -np.inf for th in prop])
    ok = np.isfinite(logp)
    m, s, ess = _weighted_moments(prop[ok], logp[ok] - logq[ok])
    assert ess > 2000
    se = sd / np.sqrt(min(ess, direct_theta.shape[0]))
    return m, s, mu, sd, se


@pytest.mark.parametrize("kind", ["raw", "logkb", "gauge_fixed_number", "gauge_fixed_zpg"])
def test_log_jacobian_by_sampling_a_known_density(kind):
    """Prior stated in (log K, A0): log K ~ N(0.3, 0.3), A0 ~ U(0.6, 1.4) per group.  Direct
    draws mapped to theta must have the moments that sampling theta with prior.logpdf
    (which carries log_jacobian) gives.  With a zero Jacobian the mean of log K moves by
    about -sigma^2 = -0.09 per group, which fails."""
    rng = np.random.default_rng(7)
    groups = np.array([0, 1, 1, 0, 1, 0, 0, 1, 1, 1])
    areas = rng.uniform(0.8, 1.2, groups.size)
    par = {"raw": params.RawParams(groups), "logkb": params.LogKB(groups),
           "gauge_fixed_number": params.GaugeFixed(groups, gauge=1.0),
           "gauge_fixed_zpg": params.GaugeFixed(groups, gauge="zpg", ref_areas=areas)}[kind]
    comps = [params.Normal(0.3, 0.3)] * 2 + [params.Uniform(0.6, 1.4)] * 2
    prior = params.Prior(par, comps, coords="logk_a0")
    n_direct = 400_000
    u = rng.normal(0.3, 0.3, (n_direct, 2))
    a0 = rng.uniform(0.6, 1.4, (n_direct, 2))
    B = np.exp(u) * a0
    if par.gauge_fixed:
        # the density conditional on the gauge condition, along the orbit: keep draws whose
        # gauge pressure is within a thin shell of the slice's, then read theta off
        pg = B @ par.fractions
        target = np.array([par.target_gauge_pressure(x) for x in u])
        keep = np.abs(pg - target) < 0.01
        u, B = u[keep], B[keep]
        assert keep.sum() > 5000
    direct = np.array([par.from_logkb(a, b) for a, b in zip(u[:60000], B[:60000])])
    m, s, mu, sd, se = _importance_check(par, prior, direct, rng)
    assert np.all(np.abs(m - mu) < 5 * se + 0.004), (m, mu, se)
    assert np.all(np.abs(s / sd - 1) < 0.05), (s, sd)


def test_log_jacobian_values():
    groups = np.array([0, 1, 1])
    th = np.array([0.2, -0.4, 1.0, 2.0])
    for par in (params.RawParams(groups), params.LogKB(groups)):
        x = th if par.kind == "logkb" else par.from_logkb(th[:2], th[2:])
        assert par.log_jacobian(x, "raw") == 0.0
        assert par.log_jacobian(x, "logkb") == 0.0
        assert par.log_jacobian(x, "logk_a0") == pytest.approx(0.2)  # -sum u
    # finite-difference check of the square maps: theta -> (u, A0)
    lk = params.LogKB(groups)
    raw = params.RawParams(groups)
    for par, x in ((lk, th), (raw, raw.from_logkb(th[:2], th[2:]))):
        J = np.empty((4, 4))
        for i in range(4):
            e = np.eye(4)[i] * 1e-6
            J[:, i] = (par.coords_of(x + e, "logk_a0") - par.coords_of(x - e, "logk_a0")) / 2e-6
        assert np.log(abs(np.linalg.det(J))) == pytest.approx(par.log_jacobian(x, "logk_a0"), abs=1e-6)
