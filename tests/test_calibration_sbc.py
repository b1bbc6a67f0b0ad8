"""Simulation-based calibration (Talts et al. 2018) on a cheap configuration, and the
synthetic likelihood's noise rule."""

import numpy as np
import pytest

from calibration import data, likelihood, params, sbc
from calibration.forward import RelaxationModel


@pytest.fixture(scope="module")
def cheap():
    ds = data.synthetic_dataset(n_cells=16, times=(0.3,), sigma=0.01, seed=2)
    gf = params.GaugeFixed(ds.groups, gauge="zpg", ref_areas=ds.tissue0.areas())
    t = ds.truth_identifiable()
    # a narrow prior so the importance-sampling bank covers every posterior
    prior = params.Prior(gf, [params.Uniform(t[0] - 0.1, t[0] + 0.1), params.Uniform(t[1] - 0.1, t[1] + 0.1),
                              params.Uniform(t[2] - 0.2, t[2] + 0.2)])
    model = RelaxationModel(ds.tissue0, ds.times, rtol=1e-4)
    return ds, gf, prior, model


def test_sbc_ranks_are_uniform_and_a_misspecified_model_is_caught(cheap):
    ds, gf, prior, model = cheap
    res = sbc.sbc_importance(gf, prior, model, ds.sigma, n_rep=120, n_bank=600, seed=2)
    print("SBC p-values (KS, chi2) per", res["names"], res["pvalues"], "median ESS", np.median(res["ess"]))
    assert np.median(res["ess"]) > 20  # the posteriors are resolved by the bank
    # 3 coordinates x 2 tests: Bonferroni at a family-wise level of 1%
    level = 0.01 / 6
    assert min(res["pvalues"]["ks"]) > level and min(res["pvalues"]["chi2"]) > level
    # negative control: the posterior assumes a 3x smaller noise -> overconfident -> non-uniform
    bad = sbc.sbc_importance(gf, prior, model, ds.sigma, n_rep=120, n_bank=600, seed=2, sigma_fit=ds.sigma / 3)
    print("misspecified p-values", bad["pvalues"])
    assert min(bad["pvalues"]["ks"] + bad["pvalues"]["chi2"]) < level


def test_synthetic_likelihood_noise_rule_and_invariance(cheap):
    ds, gf, prior, model = cheap
    sl = likelihood.SyntheticLikelihood(model, ds.frames, ds.sigma, ds.groups, seed=0)
    K = np.asarray(ds.truth["K_A"])[ds.groups]
    A0 = np.asarray(ds.truth["A0"])[ds.groups]
    n, sd, table = likelihood.choose_n_rep(sl, K, A0, n_trials=8, seed=0)
    # independent check with fresh noise seeds at the chosen n_rep
    x = model.run(K, A0)
    vals = [sl.from_prediction(x, np.random.default_rng(1000 + k)) for k in range(12)]
    assert np.std(vals, ddof=1) < 1.6
    # a stricter target forces doubling: the noise falls with the replicate count
    sl2 = likelihood.SyntheticLikelihood(model, ds.frames, ds.sigma, ds.groups, seed=0)
    n2, sd2, table2 = likelihood.choose_n_rep(sl2, K, A0, target_sd=0.25, n_trials=8, start=8, seed=0)
    assert len(table2) >= 2 and table2[0][1] > table2[-1][1] and sd2 <= 0.25
    print("synthetic likelihood: n_rep", n, "sd", sd, "; doubling table", table2)
    # exactly invariant along the gauge orbit (CRN), sensitive across it
    base = sl(K, A0)
    assert sl(K, A0 + 0.8 / K) == pytest.approx(base, abs=1e-3)  # integrator round-off only
    B = K * A0
    A0_c = np.where(ds.groups == 1, (B + 0.3) / K, A0)
    assert sl(K, A0_c) < base - 1.0


def _demo_sbc_problem():
    """The quick demo's own configuration: its tissue, times, noise and ZPG coordinates, with
    a prior around the range the demo explores (stiffness ratio and contrast of B)."""
    from calibration.forward import RelaxationModel as RM

    ds = data.synthetic_dataset(**data.QUICK)
    gf = params.GaugeFixed(ds.groups, gauge="zpg", tissue=ds.tissue0)
    # inside the fixed-topology model's domain: with K_1 >= 2 and dB_1 <= 3.5 about 10% of
    # draws need a T1 (U(log 0.5, log 5) x U(1, 5) on logK_1, dB_1: 63%, all NeedsT1)
    prior = params.Prior(gf, [params.Uniform(np.log(0.5), np.log(5.0)), params.Uniform(np.log(2.0), np.log(5.0)),
                              params.Uniform(1.0, 3.5)])
    model = RM(ds.tissue0, ds.times, rtol=1e-4)

    def factory(frames, s):
        return likelihood.Posterior(gf, prior, likelihood.GaussianLikelihood(model, frames, s))

    return ds, gf, prior, model, factory


def _sbc_check(n_rep, seed, *, n_steps=150, burn=50, misfit=5.0):
    ds, gf, prior, model, factory = _demo_sbc_problem()
    kw = dict(n_rep=n_rep, seed=seed, n_steps=n_steps, burn=burn)
    res = sbc.sbc_emcee(factory, gf, prior, model, ds.sigma, **kw)
    print("SBC (emcee, demo config) p-values", res["pvalues"], "median ESS", np.median(res["ess"]),
          "failed prior draws", res["n_failed"])
    assert res["n_low_ess"] == 0
    # every prior draw the engine could not simulate was a collapsing edge, and they are few
    assert res["n_failed_needs_t1"] == res["n_failed"] <= 0.5 * n_rep
    level = 0.01 / 6  # 3 coordinates x 2 tests, Bonferroni at 1%
    assert min(res["pvalues"]["ks"]) > level and min(res["pvalues"]["chi2"]) > level
    # negative control: the posterior assumes a smaller noise (overconfident): caught
    bad = sbc.sbc_emcee(factory, gf, prior, model, ds.sigma, sigma_fit=ds.sigma / misfit, **kw)
    print("misspecified p-values", bad["pvalues"])
    assert min(bad["pvalues"]["ks"] + bad["pvalues"]["chi2"]) < level


def test_sbc_emcee_on_the_demo_configuration_small():
    _sbc_check(20, seed=3, n_steps=100, burn=30, misfit=8.0)


@pytest.mark.slow
def test_sbc_emcee_on_the_demo_configuration_200():
    _sbc_check(200, seed=5)


def test_sbc_importance_warns_when_the_bank_cannot_resolve_the_posterior(cheap):
    ds, gf, prior, model = cheap
    with pytest.warns(sbc.SBCWarning, match="ESS"):  # 20x less noise: posteriors far narrower than the bank
        sbc.sbc_importance(gf, prior, model, ds.sigma / 20, n_rep=10, n_bank=60, seed=0)


def test_a_relaxation_that_needs_a_t1_is_named_as_such():
    """Without T1s, a trajectory whose edge collapses fails as NeedsT1 (the model's domain),
    and the same parameters run once T1s are allowed, with neighbour exchanges."""
    import vmenv
    from calibration.forward import NeedsT1, RelaxationModel as RM

    ds = data.synthetic_dataset(**data.QUICK)
    K = np.array([0.93, 1.05])[ds.groups]
    A0 = np.array([-0.54, 2.37])[ds.groups]
    with pytest.raises(NeedsT1, match="neighbour exchange") as err:
        RM(ds.tissue0, ds.times, rtol=1e-4).run(K, A0)
    assert err.value.edge < 0.1 and isinstance(err.value, vmenv.SimulationError)
    traj = vmenv.integrate(ds.tissue0.replace(K_A=K, A0=A0), float(ds.times[-1]), method="dopri5", rtol=1e-4,
                           t1=True, t2=False, save_at=ds.times)
    assert len(traj.t1_events) > 0
