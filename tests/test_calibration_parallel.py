"""A dask LocalCluster (127.0.0.1, no dashboard) gives the same results as the serial run for
the same seeds, for the emcee driver and for ABC-SMC."""

import numpy as np
import pytest

from calibration import abc, data, mcmc, params
from calibration.problem import build_problem
from calibration.forward import invariant_summaries

distributed = pytest.importorskip("dask.distributed")


@pytest.fixture(scope="module")
def client():
    cluster = distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=False, protocol="tcp", host="127.0.0.1", scheduler_port=0,
                                       dashboard_address=None)
    c = distributed.Client(cluster)
    yield c
    c.close()
    cluster.close()


@pytest.fixture(scope="module")
def problem():
    ds = data.synthetic_dataset(n_cells=16, times=(0.25, 0.5), sigma=0.002, seed=2)
    like, pars, priors, posts = build_problem(ds, 1e-4)
    return ds, like, pars, posts


def test_emcee_on_dask_equals_serial(client, problem):
    ds, _, _, posts = problem
    init = mcmc.initial_ball(ds.truth_identifiable(), 0.01, 1, 6, seed=3)
    serial = mcmc.run_ensembles(posts["gauge_fixed"], init, 5, seed=11, progress=False)
    dask_run = mcmc.run_ensembles(posts["gauge_fixed"], init, 5, seed=11, pool=client, progress=False)
    assert np.array_equal(serial.chains, dask_run.chains)
    assert np.array_equal(serial.log_prob, dask_run.log_prob)


def test_abc_smc_on_dask_equals_serial(client, problem):
    ds, like, pars, _ = problem
    lk = pars["logkb"]
    prior = params.Prior(lk, [params.Uniform(np.log(0.5), np.log(5))] * 2 + [params.Uniform(-4, 8)] * 2)
    sim = abc.SummarySimulator(lk, like.model, ds.sigma, ds.groups)
    obs = invariant_summaries(ds.tissue0, ds.frames, ds.groups)
    kw = dict(n_particles=16, n_generations=1, seed=4, batch=8, progress=False)
    serial = abc.abc_smc(sim, prior, obs, **kw)
    dask_res = abc.abc_smc(sim, prior, obs, pool=client, **kw)
    assert np.array_equal(serial.particles, dask_res.particles)
    assert np.array_equal(serial.weights, dask_res.weights)
    assert serial.epsilons == dask_res.epsilons
    # the threshold really adapted and the weights are a distribution
    assert serial.epsilons[-1] < np.inf and serial.weights.sum() == pytest.approx(1.0)
    assert np.all(serial.distances <= serial.epsilons[-1])
