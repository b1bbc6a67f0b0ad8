"""ABC-SMC against a posterior known exactly: a 2-d Gaussian toy with a conjugate posterior.

Prior theta ~ N(0, tau^2 I), summary s = theta + sigma e.  For a Euclidean distance and
threshold eps, the ABC posterior is exactly prior(theta) P(|theta - s_obs + sigma e| <= eps),
where |theta - s_obs + sigma e|^2 / sigma^2 is non-central chi-square with 2 degrees of
freedom, so its mean and sd at each generation's eps come from quadrature.  As eps falls
they tend to the conjugate posterior's.  A weight update without the kernel density (or with
the wrong kernel) is caught: the population then follows prior x kernel, not the posterior.
"""

import numpy as np
import pytest
from scipy.stats import ncx2

from calibration import abc as abcmod

TAU, SIGMA = 2.0, 0.2
S_OBS = np.array([0.7, -0.4])
POST_MEAN = S_OBS * TAU**2 / (TAU**2 + SIGMA**2)
POST_SD = SIGMA * TAU / np.sqrt(TAU**2 + SIGMA**2)


class GaussianPrior:
    def sample(self, rng, n):
        return TAU * rng.standard_normal((n, 2))

    def logpdf(self, theta):
        return float(-0.5 * np.sum(np.asarray(theta) ** 2) / TAU**2)


def simulate(task):
    theta, seed = task
    return np.asarray(theta) + SIGMA * np.random.default_rng(seed).standard_normal(2)


def abc_posterior_moments(eps, n=401):
    """Mean and sd (per coordinate) of the exact ABC posterior at threshold eps."""
    half = eps + 7 * SIGMA
    g0 = np.linspace(S_OBS[0] - half, S_OBS[0] + half, n)
    g1 = np.linspace(S_OBS[1] - half, S_OBS[1] + half, n)
    X, Y = np.meshgrid(g0, g1, indexing="ij")
    nc = ((X - S_OBS[0]) ** 2 + (Y - S_OBS[1]) ** 2) / SIGMA**2
    dens = np.exp(-0.5 * (X**2 + Y**2) / TAU**2) * ncx2.cdf(eps**2 / SIGMA**2, 2, nc)
    dens /= dens.sum()
    mean = np.array([np.sum(dens * X), np.sum(dens * Y)])
    sd = np.sqrt([np.sum(dens * (X - mean[0]) ** 2), np.sum(dens * (Y - mean[1]) ** 2)])
    return mean, sd


def weighted_moments(theta, w):
    mean = w @ theta
    return mean, np.sqrt(w @ (theta - mean) ** 2)


def run(kernel="olcm", **kw):
    kw = dict(n_particles=800, n_generations=12, alpha=0.5, seed=0, progress=False, adaptive_scale=False,
              scale=np.ones(2), eps_target=0.08, kernel=kernel, min_acceptance=0.002) | kw
    return abcmod.abc_smc(simulate, GaussianPrior(), S_OBS, **kw)


def mismatch(res):
    """Largest error of the weighted mean and sd over the generations, in units of their
    Monte Carlo standard errors (sd / sqrt(ESS) and sd / sqrt(2 ESS))."""
    worst = 0.0
    for (theta, w), eps, ess in zip(res.history[1:], res.epsilons[1:], res.ess[1:]):
        mean, sd = weighted_moments(theta, w)
        m_ex, sd_ex = abc_posterior_moments(eps)
        worst = max(worst, np.max(np.abs(mean - m_ex) / (sd_ex / np.sqrt(ess))),
                    np.max(np.abs(sd - sd_ex) / (sd_ex / np.sqrt(2 * ess))))
    return worst


@pytest.mark.parametrize("kernel", abcmod.KERNELS)
def test_abc_smc_matches_the_exact_abc_posterior_and_tends_to_the_conjugate_one(kernel):
    res = run(kernel)
    assert res.reached_eps_target and not res.stopped_early
    assert res.epsilons[-1] == pytest.approx(0.08)  # the last threshold is the target, not below it
    assert "reached eps_target" in res.stop_reason
    assert len(res.epsilons) >= 6
    # every generation matches the exact ABC posterior at its own eps, within 4.5 MC errors
    assert mismatch(res) < 4.5, mismatch(res)
    # and as eps falls, the population tends to the conjugate posterior
    err = [np.max(np.abs(weighted_moments(t, w)[1] - POST_SD)) for t, w in res.history[1:]]
    assert err[-1] < 0.1 * err[0]
    mean, sd = weighted_moments(res.particles, res.weights)
    assert np.all(np.abs(mean - POST_MEAN) < 4 * POST_SD / np.sqrt(res.ess[-1]))
    assert np.all(np.abs(sd / POST_SD - 1) < 0.12)


@pytest.mark.parametrize("broken", ["no kernel density", "global kernel density"])
def test_the_exact_posterior_check_catches_wrong_weights(monkeypatch, broken):
    """The negative control: with the kernel density left out of the weight update, or the
    local kernel's density replaced by a global one, the same check fails."""
    real = abcmod._kernel_logpdf

    def wrong(x, centres, log_w, chol, chunk=256):
        if broken == "no kernel density":
            return np.zeros(len(x))
        glob = np.linalg.cholesky(2.0 * np.cov(centres, rowvar=False, aweights=np.exp(log_w)))
        return real(x, centres, log_w, np.broadcast_to(glob, chol.shape), chunk)

    monkeypatch.setattr(abcmod, "_kernel_logpdf", wrong)
    assert mismatch(run()) > 6


def test_kernel_logpdf_matches_a_direct_mixture_sum():
    from scipy.stats import multivariate_normal

    rng = np.random.default_rng(0)
    centres = rng.standard_normal((5, 3))
    A = rng.standard_normal((5, 3, 3))
    covs = A @ A.transpose(0, 2, 1) + 0.1 * np.eye(3)
    w = rng.random(5)
    w /= w.sum()
    x = rng.standard_normal((7, 3))
    direct = np.log([sum(wj * multivariate_normal(c, S).pdf(xi) for wj, c, S in zip(w, centres, covs)) for xi in x])
    got = abcmod._kernel_logpdf(x, centres, np.log(w), np.linalg.cholesky(covs), chunk=3)
    np.testing.assert_allclose(got, direct, rtol=1e-10)


def test_olcm_covariance_is_the_weighted_second_moment_about_each_particle():
    rng = np.random.default_rng(1)
    theta = rng.standard_normal((30, 2))
    w = rng.random(30)
    w /= w.sum()
    dist = rng.random(30)
    chol = abcmod._kernel_chol("olcm", theta, w, dist, 0.5)
    sel = dist <= 0.5
    ws = w[sel] / w[sel].sum()
    for i in (0, 7, 29):
        dev = theta[sel] - theta[i]
        np.testing.assert_allclose(chol[i] @ chol[i].T, (dev * ws[:, None]).T @ dev, rtol=1e-8)


def test_adaptive_population_size_holds_the_ess_at_its_target():
    fixed = run(n_particles=300, eps_target=0.05)
    adaptive = run(n_particles=300, eps_target=0.05, adaptive_population=True, max_particles=2000)
    assert adaptive.n_particles[0] == 300 and max(adaptive.n_particles) > 300
    assert all(300 <= n <= 2000 for n in adaptive.n_particles)
    # a fixed population's ESS falls short of its size; the adaptive one's is near the target
    assert np.median(np.array(fixed.ess[2:]) / 300) < 0.85
    assert 0.85 < np.median(np.array(adaptive.ess[2:]) / 300) < 1.3
    assert mismatch(adaptive) < 4.5


def test_eps_target_may_depend_on_the_scale_and_stops_without_a_warning(recwarn):
    seen = []

    def target(scale):
        seen.append(scale.copy())
        return 0.15 / float(np.mean(scale))

    res = run(n_particles=200, adaptive_scale=True, scale=None, eps_target=target)
    assert res.reached_eps_target and len(seen) == res.n_generations_done
    assert res.epsilons[-1] == pytest.approx(0.15 / np.mean(res.scale))
    assert not [w for w in recwarn if issubclass(w.category, abcmod.ABCEarlyStopWarning)]
    with pytest.raises(ValueError, match="eps_target"):
        run(n_particles=50, eps_target=lambda s: float("nan"))
    with pytest.raises(ValueError, match="kernel"):
        run(kernel="gauss")


def test_a_run_that_ends_on_its_generation_count_says_so():
    res = run(n_particles=100, n_generations=2, eps_target=None)
    assert res.stop_reason == "completed all 2 generations" and not res.reached_eps_target
    assert res.n_generations_done == 2 and len(res.n_particles) == 3


def test_a_run_stopped_by_its_budget_keeps_the_last_generations_scale_and_distances():
    res = run(n_particles=100, adaptive_scale=True, scale=None, eps_target=None, max_sims=3000, warn=False)
    assert res.stopped_early and "max_sims=3000" in res.stop_reason
    assert res.n_sims <= 3000
    np.testing.assert_array_equal(res.scale, res.scales[-1])
    assert np.all(res.distances <= res.epsilons[-1])  # the population's own threshold, in its own scale
