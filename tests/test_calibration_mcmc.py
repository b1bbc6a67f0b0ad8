"""emcee driver: resume from HDF5 equals an uninterrupted run; bad configuration errors
before sampling; forward-model failures are counted -inf, not NaN."""

import warnings

import numpy as np
import pytest

from calibration import data, likelihood, mcmc, params
from calibration.problem import build_problem


@pytest.fixture(scope="module")
def problem():
    ds = data.synthetic_dataset(n_cells=16, times=(0.25, 0.5), sigma=0.002, seed=2)
    like, pars, priors, posts = build_problem(ds, 1e-4)
    return ds, posts["gauge_fixed"]


class Killed(Exception):
    pass


class Dies:
    """A log-probability that is 'killed' (raises) after n calls, like a job that is stopped."""

    def __init__(self, post, n):
        self.post, self.n, self.calls = post, n, 0

    def __call__(self, th):
        self.calls += 1
        if self.calls > self.n:
            raise Killed
        return self.post(th)


def _init(ds, n_ens=2, n_walk=6, seed=0):
    truth = ds.truth_identifiable()
    return mcmc.initial_ball(truth, 0.01, n_ens, n_walk, seed)


def test_killed_run_resumed_from_hdf5_equals_uninterrupted(problem, tmp_path):
    ds, post = problem
    init = _init(ds)
    full = mcmc.run_ensembles(post, init, 12, seed=5, backend=tmp_path / "a.h5", progress=False)
    # kill during ensemble 0's 7th step (6 walkers initial + 6 per step... mid-step)
    with pytest.raises(Killed):
        mcmc.run_ensembles(Dies(post, 6 + 6 * 6 + 2), init, 12, seed=5, backend=tmp_path / "b.h5", progress=False)
    part = mcmc.load_run(tmp_path / "b.h5")
    assert 0 < part.n_steps < 12
    resumed = mcmc.run_ensembles(post, init, 12, seed=5, backend=tmp_path / "b.h5", progress=False)
    assert np.array_equal(resumed.chains, full.chains)
    assert np.array_equal(resumed.log_prob, full.log_prob)
    # and the in-memory run with the same seed is the same chain too
    mem = mcmc.run_ensembles(post, init, 12, seed=5, progress=False)
    assert np.array_equal(mem.chains, full.chains)
    # a different seed gives a different chain (the seed is really used)
    other = mcmc.run_ensembles(post, init, 12, seed=6, progress=False)
    assert not np.array_equal(other.chains, full.chains)


def test_resume_with_another_seed_or_shape_is_refused(problem, tmp_path):
    ds, post = problem
    init = _init(ds)
    mcmc.run_ensembles(post, init, 3, seed=1, backend=tmp_path / "c.h5", progress=False)
    with pytest.raises(ValueError, match="seed"):
        mcmc.run_ensembles(post, init, 6, seed=2, backend=tmp_path / "c.h5", progress=False)
    with pytest.raises(ValueError, match="walkers"):
        mcmc.run_ensembles(post, _init(ds, n_walk=8), 6, seed=1, backend=tmp_path / "c.h5", progress=False)


class Counting:
    def __init__(self, post):
        self.post, self.calls = post, 0

    def __call__(self, th):
        self.calls += 1
        return self.post(th)


def test_bad_configuration_errors_before_any_sampling(problem, tmp_path):
    ds, post = problem
    f = Counting(post)
    with pytest.raises(ValueError, match="fewer than 2 x ndim"):
        mcmc.run_ensembles(f, _init(ds, n_walk=5), 10, seed=0, progress=False)
    with pytest.raises(ValueError, match="shape"):
        mcmc.run_ensembles(f, np.zeros((6, 3)), 10, seed=0, progress=False)
    bad = _init(ds)
    bad[0, 0, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        mcmc.run_ensembles(f, bad, 10, seed=0, progress=False)
    assert f.calls == 0
    outside = _init(ds)
    outside[1, 2, 2] = 50.0  # dB outside its prior
    with pytest.raises(ValueError, match="ensemble 1: initial walker 2"):
        mcmc.run_ensembles(f, outside, 10, seed=0, backend=tmp_path / "d.h5", progress=False)
    # only initial log-probabilities were evaluated, no step was taken or stored
    assert f.calls <= outside.shape[0] * outside.shape[1]
    assert not (tmp_path / "d.h5").exists()


def test_bad_data_errors():
    ds = data.synthetic_dataset(n_cells=16, times=(0.25, 0.5), sigma=0.002, seed=2)
    from calibration.forward import RelaxationModel
    m = RelaxationModel(ds.tissue0, ds.times)
    with pytest.raises(ValueError, match="shape"):
        likelihood.GaussianLikelihood(m, ds.frames[:1], ds.sigma)
    nan = ds.frames.copy()
    nan[1, 3, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        likelihood.GaussianLikelihood(m, nan, ds.sigma)
    with pytest.raises(ValueError, match="frame 1, vertex 3"):
        data.Dataset(ds.tissue0, ds.times, nan, ds.sigma, ds.groups)
    with pytest.raises(ValueError, match="frames has shape"):
        data.Dataset(ds.tissue0, ds.times, ds.frames[:, :5], ds.sigma, ds.groups)
    with pytest.raises(ValueError, match="sigma"):
        data.Dataset(ds.tissue0, ds.times, ds.frames, -1.0, ds.groups)


def test_forward_failure_is_counted_minus_inf_with_warning(problem):
    ds, post = problem
    gf = post.param
    # a huge stiffness contrast with extreme target areas breaks the mesh
    bad = np.array([np.log(0.2), np.log(10.0), 11.0])
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        lp, failed = post(bad)
    if failed:
        assert lp == -np.inf and post.n_failed >= 1
        assert any(issubclass(x.category, likelihood.ForwardModelWarning) for x in w)
    else:  # the engine coped: the value must then be finite, never NaN
        assert np.isfinite(lp)

    class Broken:
        model = None

        def __call__(self, K, A0):
            import vmenv
            raise vmenv.SimulationError("boom")

    p2 = likelihood.Posterior(gf, post.prior, Broken())
    with pytest.warns(likelihood.ForwardModelWarning, match="1 failures"):
        assert p2(ds.truth_identifiable()) == (-np.inf, 1.0)


class FailsBeyond:
    """A cheap picklable log-likelihood (Gaussian in log K_A) whose 'forward run' fails where
    log K_A of cell 0 exceeds ``bound``, as the engine's does for extreme parameters."""

    def __init__(self, centre, bound):
        self.centre, self.bound = centre, bound

    def __call__(self, K, A0):
        import vmenv

        if np.log(K[0]) > self.bound:
            raise vmenv.SimulationError("the mesh became invalid")
        return -0.5 * float(np.sum((np.log(K) - self.centre) ** 2) / 0.3 ** 2)


def test_failures_are_counted_across_pool_workers_and_reported_once(problem):
    import multiprocessing as mp

    ds, post = problem
    gf = post.param
    truth = ds.truth_identifiable()
    K0, _ = gf.cell_parameters(truth)
    centre = np.log(K0)
    fails = likelihood.Posterior(gf, post.prior, FailsBeyond(centre, float(centre[0]) + 0.1))
    init = mcmc.initial_ball(truth - np.array([0.3, 0.0, 0.0]), 0.02, 2, 6, seed=1)

    class Counted:
        """Serial reference: counts the failure flags in this process."""

        def __init__(self, f):
            self.f, self.n = f, 0

        def __call__(self, th):
            lp, failed = self.f(th)
            self.n += int(failed)
            return lp, failed

    ref = Counted(fails.silenced())
    serial_ref = mcmc.run_ensembles(ref, init, 30, seed=3, progress=False, warn_failures=False)
    assert serial_ref.n_failed == ref.n > 0  # (the initial walkers, evaluated outside the map, do not fail)
    assert serial_ref.n_evaluations == 2 * 30 * 6
    with mp.get_context("fork").Pool(2) as pool, warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        run = mcmc.run_ensembles(fails, init, 30, seed=3, pool=pool, progress=False, label="test")
    assert np.array_equal(run.chains, serial_ref.chains)
    assert run.n_failed == serial_ref.n_failed  # every worker's failures reach the caller
    fw = [x for x in w if issubclass(x.category, likelihood.ForwardModelWarning)]
    assert len(fw) == 1, [str(x.message) for x in fw]  # once per run, not once per failure
    msg = str(fw[0].message)
    assert "\n" not in msg and msg.startswith("test run: ") and f"{run.n_failed:,} of 360 " in msg
    assert "failures so far" not in msg
    assert fails.n_failed == 0  # the caller's posterior is not the (per-process) counter
