"""On a free border the gauge symmetry is broken: P_g = <K_A A0> is identifiable.

Fits a free-border tissue with line tension in log-K-B coordinates (gauge fixing is
refused there, see docs/calibration.md) and compares the posterior sd of P_g with its prior
sd; on a periodic tissue the same ratio is about 1 (the flat ridge).  Small budget (~1 min).
Run from the repository root: ``python examples/free_border_pg.py``.
"""

import numpy as np

from calibration import data, diagnostics as diag, likelihood, mcmc, params
from calibration.problem import find_map, laplace_cov


def main(n_steps=300, seed=0):
    t0 = data.free_border_tissue(12, 2, seed=3, line_tension=0.1)
    ds = data.synthetic_dataset(K_A=(1.0, 2.0), A0=(0.9, 1.2), times=(0.25, 0.5), sigma=0.002, seed=3, tissue=t0)
    like = likelihood.GaussianLikelihood.from_dataset(ds, rtol=1e-5)
    lk = params.LogKB(ds.groups)
    prior = params.Prior(lk, [params.Uniform(np.log(0.2), np.log(10.0))] * 2 + [params.Uniform(-4.0, 8.0)] * 2)
    post = likelihood.Posterior(lk, prior, like)
    try:
        params.GaugeFixed(ds.groups, gauge="zpg", tissue=ds.tissue0)
    except ValueError as exc:
        print("GaugeFixed refused:", str(exc)[:160], "...")
    K = np.asarray(ds.truth["K_A"])
    truth = lk.from_logkb(np.log(K), K * np.asarray(ds.truth["A0"]))
    x_map = find_map(post.silenced(), truth + np.array([0.1, -0.1, 0.3, 0.3]))
    cov = laplace_cov(post.silenced(), x_map)
    init = x_map + np.random.default_rng(seed).standard_normal((2, 10, 4)) @ np.linalg.cholesky(cov).T
    run = mcmc.run_ensembles(post, init, n_steps, seed=seed, progress=False, names=lk.names,
                             moves=[(mcmc.GaussianIndependenceMove(x_map, 2.25 * cov), 0.8)])
    s = run.flat(n_steps // 3)
    pg = lk.many(lambda th: np.array([lk.gauge_pressure(th)]), s)[..., 0]
    pg_prior = lk.many(lambda th: np.array([lk.gauge_pressure(th)]), prior.sample(np.random.default_rng(1), 4000))
    print(f"P_g: truth {lk.gauge_pressure(truth):.4f}, posterior {pg.mean():.4f} +- {pg.std():.4f}; "
          f"posterior sd / prior sd = {pg.std() / pg_prior.std():.4f}")
    along, across = diag.orbit_spread(lk, s)
    print(f"spread along the orbit / across it = {along / across:.2f} (a periodic tissue: > 20, the ridge)")
    return pg, pg_prior


if __name__ == "__main__":
    main()
