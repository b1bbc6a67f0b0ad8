"""The calibration problem of the demo as a library: its parameterisations, priors and
posteriors for a data set (:func:`build_problem`), the maximum a posteriori point
(:func:`find_map`) and the Laplace covariance there (:func:`laplace_cov`).  ``vmcal demo``
and the tests build on it.
"""

from __future__ import annotations

import numpy as np

from . import likelihood, params

LOGK_RANGE = (np.log(0.2), np.log(10.0))
B_RANGE = (-4.0, 8.0)


def build_problem(ds, rtol):
    """Parameterisations, priors and posteriors of the demo for a data set.

    One physical prior: ``log K_A_g ~ U(log 0.2, log 10)``, ``B_g ~ U(-4, 8)`` (bounded along
    the orbit, as a run without gauge fixing needs); for raw (K_A, A0) it is the same prior
    stated in log-K/B coordinates (Jacobian 1); the gauge-fixed run uses ZPG at the initial
    frame and ``dB_g ~ U(-12, 12)``, the range ``B_RANGE`` allows.
    """
    like = likelihood.GaussianLikelihood.from_dataset(ds, rtol=rtol)
    g = ds.groups
    G = ds.n_groups
    ref = ds.tissue0.areas()
    lk = params.LogKB(g)
    raw = params.RawParams(g)
    gf = params.GaugeFixed(g, gauge="zpg", ref_areas=ref)
    ulog = params.Uniform(*LOGK_RANGE)
    ub = params.Uniform(*B_RANGE)
    width = B_RANGE[1] - B_RANGE[0]
    priors = {
        "logkb": params.Prior(lk, [ulog] * G + [ub] * G),
        "raw": params.Prior(raw, [ulog] * G + [ub] * G, coords="logkb"),
        "gauge_fixed": params.Prior(gf, [ulog] * G + [params.Uniform(-width, width)] * (G - 1)),
    }
    pars = {"logkb": lk, "raw": raw, "gauge_fixed": gf}
    posts = {k: likelihood.Posterior(pars[k], priors[k], like) for k in pars}
    return like, pars, priors, posts


def find_map(post, x0, *, maxiter=400):
    """Nelder-Mead maximum of the log posterior from x0."""
    from scipy.optimize import minimize

    res = minimize(lambda x: -post.log_prob(x), np.asarray(x0, float), method="Nelder-Mead",
                   options={"maxiter": maxiter, "xatol": 1e-6, "fatol": 1e-3})
    return res.x


def laplace_cov(post, x, *, h=1e-3):
    """Covariance of the Laplace approximation (finite-difference Hessian at x)."""
    d = x.size
    f0 = post.log_prob(x)
    H = np.empty((d, d))
    for i in range(d):
        for j in range(i, d):
            ei = np.eye(d)[i] * h
            ej = np.eye(d)[j] * h
            H[i, j] = H[j, i] = (post.log_prob(x + ei + ej) - post.log_prob(x + ei - ej)
                                 - post.log_prob(x - ei + ej) + post.log_prob(x - ei - ej)) / (4 * h * h)
    del f0
    cov = np.linalg.inv(-H)
    w, V = np.linalg.eigh(cov)
    return (V * np.maximum(w, 1e-12)) @ V.T
