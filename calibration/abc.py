"""Approximate Bayesian computation on gauge-invariant summaries: rejection and ABC-SMC.

ABC-SMC (Beaumont et al. 2009, adaptive thresholds as in Del Moral et al. 2012): generation
0 draws ``n_particles`` from the prior; each next threshold is the ``alpha`` quantile of the
previous generation's distances (never below ``eps_target``); particles are resampled by
weight, moved with a Gaussian kernel (by default the local optimal covariance of Filippi et
al. 2013), simulated and accepted below the threshold until the generation is full; weights
are ``prior / sum_j w_j K_j(theta | theta_j)``; the effective sample size ``1 / sum w^2`` is
recorded per generation and, optionally, sets the next generation's size.

Determinism: every random number is drawn in the calling process (including one seed per
simulation, passed with the task), proposals are made in batches whose size depends on
earlier results only and are accepted in order, so the result depends on ``seed`` only, not
on the pool or its number of workers.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from scipy.special import logsumexp

import vmenv

from vmenv import validate
from vmenv.errors import InputError

from .forward import add_noise, invariant_summaries
from .parallel import as_map

__all__ = ["SummarySimulator", "ABCResult", "ABCEarlyStopWarning", "abc_rejection", "abc_smc"]


class SummarySimulator:
    """``(theta, seed) -> summaries`` of a noisy simulated trajectory (None on failure).

    Picklable, so it can be shipped to process pools and dask workers.
    """

    def __init__(self, param, model, sigma, groups):
        param.check_tissue(model.tissue0, f"SummarySimulator in {type(param).__name__} coordinates")
        self.param = param
        self.model = model
        self.sigma = float(sigma)
        self.groups = np.asarray(groups)

    def __call__(self, task):
        theta, seed = task
        if not self.param.in_domain(theta):
            return None
        K, A0 = self.param.cell_parameters(np.asarray(theta, dtype=float))
        try:
            x = self.model.run(K, A0)
        except vmenv.SimulationError:
            return None
        x = add_noise(x, self.sigma, np.random.default_rng(seed))
        return invariant_summaries(self.model.tissue0, x, self.groups)


class ABCEarlyStopWarning(RuntimeWarning):
    """abc_smc stopped before its last generation (acceptance collapsed or the simulation
    budget ran out); the result holds the last complete generation and says why."""


@dataclass
class ABCResult:
    """Particles ``(N, ndim)`` with normalised ``weights`` and their ``distances``; per
    generation the threshold ``epsilons`` (inf for the prior one), ``ess``, ``acceptance``
    ``scales`` (the distance's per-summary scale used), ``n_particles`` and ``eps_targets``;
    ``n_sims`` simulations, of which ``n_failed`` failed; ``stop_reason`` says how the run
    ended (the requested generations done, ``eps_target`` reached
    (``reached_eps_target``), or ``stopped_early``: acceptance collapsed or the budget ran
    out); ``n_generations_done`` counts generations after the prior one."""

    particles: np.ndarray
    weights: np.ndarray
    distances: np.ndarray
    epsilons: list = field(default_factory=list)
    ess: list = field(default_factory=list)
    acceptance: list = field(default_factory=list)
    n_sims: int = 0
    n_failed: int = 0
    runtime_s: float = 0.0
    scale: np.ndarray | None = None
    history: list = field(default_factory=list)  # (particles, weights) per generation
    scales: list = field(default_factory=list)
    n_sims_per_generation: list = field(default_factory=list)
    stopped_early: bool = False
    stop_reason: str = ""
    n_generations_done: int = 0
    n_particles: list = field(default_factory=list)
    eps_targets: list = field(default_factory=list)  # nan where no target was set
    reached_eps_target: bool = False
    kernel: str = ""

    def resample(self, n, seed=0):
        rng = np.random.default_rng(seed)
        return self.particles[rng.choice(len(self.weights), n, p=self.weights)]


def _check_observed(observed):
    s = validate.finite_array("observed", observed).ravel()
    if s.size == 0:
        raise InputError("observed summaries must be a non-empty finite vector")
    return s


def _checked(summaries, observed):
    """The simulator's outputs as float vectors (None where it failed), each as long as the
    observed summaries: a simulator of another length is a mistake to name, not a failed
    simulation to count (its distance would silently be infinite, or the scale ragged)."""
    out = []
    for i, s in enumerate(summaries):
        if s is None:
            out.append(None)
            continue
        try:
            v = np.asarray(s, dtype=float).ravel()
        except (TypeError, ValueError):
            raise InputError(f"the simulator returned {type(s).__name__} for proposal {i}; it must return a vector "
                             f"of {observed.size} summaries (or None when a simulation fails)") from None
        if v.size != observed.size:
            raise InputError(f"the simulator returned {v.size} summaries for proposal {i}, but observed has "
                             f"{observed.size}; they must be the same summaries")
        out.append(v)
    return out


def _distances(summaries, observed, scale):
    d = np.full(len(summaries), np.inf)
    for i, s in enumerate(summaries):
        if s is not None and s.shape == observed.shape and np.all(np.isfinite(s)):
            d[i] = float(np.sqrt(np.sum(((s - observed) / scale) ** 2)))
    return d


def _good(summaries):
    return [s for s in summaries if s is not None and np.all(np.isfinite(s))]


def _all_failed(n, what):
    return RuntimeError(f"every simulation of {what} failed ({n} of {n}): the simulator returned None or "
                        "non-finite summaries for all of them, so there is nothing to compare with the data. "
                        "Check the simulator on a point you trust (e.g. simulator((theta, 0))) and the prior's range")


def _robust_scale(summaries):
    """Per-summary MAD (scaled to a normal sd) of the successful summaries; the sd where the
    MAD is 0 (Prangle 2017: an adaptive distance scales each summary by its spread)."""
    good = np.array(_good(summaries))
    mad = np.median(np.abs(good - np.median(good, axis=0)), axis=0) * 1.4826
    return np.where(mad > 0, mad, np.maximum(np.std(good, axis=0), 1e-12))


def abc_rejection(simulator, prior, observed, *, n_sims, quantile=0.05, scale=None, seed, pool=None,
                  progress=True):
    """Rejection ABC: keep the ``quantile`` fraction of ``n_sims`` prior draws closest to
    ``observed`` (weights equal)."""
    observed = _check_observed(observed)
    validate.in_range("quantile", quantile, 0, 1, where="abc_rejection", closed=(False, True))
    n_sims = validate.integer("n_sims", n_sims, where="abc_rejection", minimum=1, maximum=MAX_PARTICLES)
    rng = np.random.default_rng(seed)
    t0 = time.perf_counter()
    theta = prior.sample(rng, int(n_sims))
    seeds = rng.integers(0, 2**63 - 1, int(n_sims))
    summaries = _checked(_map_progress(as_map(pool), simulator, list(zip(theta, seeds)), progress, "ABC rejection"),
                         observed)
    if not _good(summaries):
        raise _all_failed(int(n_sims), "the prior draws")
    scale = _robust_scale(summaries) if scale is None else np.asarray(scale, dtype=float)
    d = _distances(summaries, observed, scale)
    keep = np.argsort(d, kind="stable")[: max(1, int(round(quantile * n_sims)))]
    n = keep.size
    return ABCResult(theta[keep], np.full(n, 1.0 / n), d[keep], epsilons=[float(d[keep].max())], ess=[float(n)],
                     acceptance=[n / n_sims], n_sims=int(n_sims), n_failed=int(np.sum(~np.isfinite(d))),
                     runtime_s=time.perf_counter() - t0, scale=scale)


def _map_progress(mapper, fn, tasks, progress, desc):
    if not progress:
        return mapper(fn, tasks)
    from tqdm.auto import tqdm

    out = []
    chunk = max(1, len(tasks) // 20)
    with tqdm(total=len(tasks), desc=desc) as bar:
        for i in range(0, len(tasks), chunk):
            out.extend(mapper(fn, tasks[i:i + chunk]))
            bar.update(min(chunk, len(tasks) - i))
    return out


def _kernel_logpdf(x, centres, log_w, chol, chunk=256):
    """log sum_j w_j N(x; centre_j, L_j L_j^T) for each row of x, with one Cholesky factor
    ``L_j`` per centre (``chol`` of shape (N, d, d))."""
    inv = np.linalg.inv(chol)
    log_norm = np.sum(np.log(np.diagonal(chol, axis1=1, axis2=2)), axis=1) + 0.5 * x.shape[1] * np.log(2 * np.pi)
    out = np.empty(len(x))
    for a in range(0, len(x), chunk):  # chunks bound the (rows, N, d) temporary
        z = np.einsum("jab,mjb->mja", inv, x[a:a + chunk, None, :] - centres[None])
        out[a:a + chunk] = logsumexp(log_w[None] - log_norm[None] - 0.5 * np.sum(z * z, axis=-1), axis=1)
    return out


def _cholesky(cov):
    """Cholesky factors of (stacked) covariances, with a jitter of 1e-10 of the trace so a
    population that has collapsed onto a line still gives a proper kernel."""
    cov = np.asarray(cov, dtype=float)
    k = cov.shape[-1]
    tr = np.trace(cov, axis1=-2, axis2=-1)[..., None, None]
    return np.linalg.cholesky(cov + 1e-10 * np.maximum(tr, 1e-300) * np.eye(k))


KERNELS = ("olcm", "mvn")
# bounds on a run's size: each particle is a forward simulation, so more than a million per
# generation (or more than a thousand generations) is a mistyped number, not a plan
MAX_PARTICLES = 1_000_000
MAX_GENERATIONS = 1000


def _kernel_chol(kernel, theta, w, dist, eps):
    """Cholesky factors ``(N, d, d)`` of the perturbation kernel around each particle.

    ``"mvn"``: one Gaussian of twice the weighted covariance of the whole population
    (Beaumont et al. 2009).  ``"olcm"``: the optimal local covariance matrix of Filippi et
    al. (2013): around particle i, ``sum_k w~_k (theta_k - theta_i)(theta_k - theta_i)^T``
    over the particles k already below the next threshold ``eps`` (weights renormalised
    over them), i.e. their covariance plus the outer product of the offset of theta_i from
    their mean.  It proposes where the next generation will be accepted, so the acceptance
    rate stays high as epsilon shrinks, where the global kernel's does not.
    """
    n, k = theta.shape
    if kernel == "mvn":
        return np.broadcast_to(_cholesky(2.0 * np.atleast_2d(np.cov(theta, rowvar=False, aweights=w))), (n, k, k))
    sel = np.flatnonzero((dist <= eps) & (w > 0))
    if sel.size < k + 1:  # too few below eps to span the space: the k + 1 closest
        sel = np.argsort(np.where(w > 0, dist, np.inf), kind="stable")[: k + 1]
    ws = w[sel] / w[sel].sum() if w[sel].sum() > 0 else np.full(sel.size, 1.0 / sel.size)
    mean = ws @ theta[sel]
    dev = theta[sel] - mean
    cov = (dev * ws[:, None]).T @ dev
    off = mean[None, :] - theta
    return _cholesky(cov[None] + off[:, :, None] * off[:, None, :])


def _next_size(n_prev, ess_prev, ess_target, n_max):
    """Particles for the next generation so its ESS reaches ``ess_target``, assuming the
    ratio ESS / N of the last generation carries over (the weights' degeneracy is set by
    how well the kernel matches the next target, which changes slowly between generations)."""
    return int(min(n_max, max(ess_target, np.ceil(n_prev * ess_target / max(ess_prev, 1.0)))))


def _batch_size(needed, accepted, tried, last_acceptance, n):
    """Proposals for the next map call when no fixed batch is set: enough to fill the
    generation at the acceptance rate seen so far in it (the last generation's before the
    first call), so a generation wastes little beyond its last acceptance; between
    ``min(needed, 8)`` and ``20 n``.  A function of earlier results only, so the run stays
    reproducible from its seed whatever the pool."""
    rate = accepted / tried if accepted else (last_acceptance if tried == 0 else 0.5 / tried)
    return int(min(20 * n, max(min(needed, 8), np.ceil(needed / max(rate, 1e-12)))))


def _target(eps_target, scale):
    if eps_target is None:
        return None
    t = float(eps_target(scale)) if callable(eps_target) else float(eps_target)
    if not np.isfinite(t) or t < 0:
        raise InputError(f"eps_target must be finite and >= 0, got {t}")
    return t


def abc_smc(simulator, prior, observed, *, n_particles=200, n_generations=5, alpha=0.5, seed, pool=None,
            batch=None, scale=None, min_acceptance=0.01, progress=True, adaptive_scale=True, max_sims=None,
            eps_target=None, warn=True, kernel="olcm", adaptive_population=False, ess_target=None,
            max_particles=None):
    """ABC-SMC with an adaptive distance, threshold schedule, kernel and population size.

    Each generation's threshold is the ``alpha`` quantile of the previous generation's
    distances (Del Moral et al. 2012).  With ``adaptive_scale`` (default) the distance is
    re-scaled every generation by the MAD of the summaries simulated in the previous
    generation (Prangle 2017), and the previous distances are recomputed with it before the
    quantile is taken: as the population contracts, summaries that the data pin down get
    the weight they deserve and the threshold keeps falling to the scale of simulations at
    the truth instead of stalling on the prior's scale.  Particles are moved with a local
    kernel (``kernel="olcm"``, Filippi et al. 2013; see :func:`_kernel_chol`) and weighted
    ``prior / sum_j w_j K_j(theta | theta_j)`` with that same kernel.  With
    ``adaptive_population`` each generation's size is chosen so its effective sample size
    ``1 / sum w^2`` reaches ``ess_target`` (see :func:`_next_size`).

    Parameters
    ----------
    simulator : callable ``(theta, seed) -> summaries or None`` (e.g. :class:`SummarySimulator`)
    prior : :class:`calibration.params.Prior` (sampled in its parameterisation's coordinates)
    observed : observed summaries
    n_particles : population size (with ``adaptive_population``: of the prior generation)
    n_generations : the most generations after the prior one
    alpha : quantile of the previous distances used as the next threshold
    seed : int; pool : None, Pool/Executor or dask Client
    batch : proposals simulated per map call (default: as many as the acceptance rate says
        will fill the generation, see :func:`_batch_size`); part of the seed contract:
        results are reproducible for a fixed (seed, batch)
    scale : per-summary scale of the distance (default: MAD of the prior generation; with
        ``adaptive_scale`` only the starting scale)
    min_acceptance : stop when a generation's acceptance rate falls below this
    max_sims : stop when this many simulations have been made (None: no budget)
    eps_target : a threshold to stop at (e.g. the distance of simulations at a known
        truth), or a callable ``scale -> threshold`` for one that depends on the current
        distance scale; no threshold is set below it, and the run stops once it is reached
    warn : warn (:class:`ABCEarlyStopWarning`, once) if the run stopped before
        ``n_generations`` for a reason other than reaching ``eps_target``
    kernel : ``"olcm"`` (default, local) or ``"mvn"`` (twice the global covariance)
    adaptive_population : choose each generation's size from the last one's ESS
    ess_target : the ESS each generation aims at (default ``n_particles``)
    max_particles : the largest generation (default ``4 * ess_target``)

    Returns
    -------
    ABCResult (``stop_reason`` says how it ended; ``stopped_early`` and
    ``n_generations_done`` whether and where it fell short)

    Raises
    ------
    RuntimeError
        If every simulation of the prior generation fails.
    """
    import warnings

    observed = _check_observed(observed)
    N = validate.integer("n_particles", n_particles, where="abc_smc", minimum=2, maximum=MAX_PARTICLES)
    validate.in_range("alpha", alpha, 0, 1, where="abc_smc", closed=(False, False))
    n_generations = validate.integer("n_generations", n_generations, where="abc_smc", minimum=0,
                                     maximum=MAX_GENERATIONS)
    validate.in_range("min_acceptance", min_acceptance, 0, 1, where="abc_smc")
    if max_sims is not None:
        validate.integer("max_sims", max_sims, where="abc_smc", minimum=1)
    validate.one_of("kernel", kernel, KERNELS, where="abc_smc")
    ess_target = N if ess_target is None else validate.integer("ess_target", ess_target, where="abc_smc", minimum=2)
    max_particles = 4 * ess_target if max_particles is None else validate.integer(
        "max_particles", max_particles, where="abc_smc", minimum=2, maximum=MAX_PARTICLES)
    if not (2 <= ess_target <= max_particles):
        raise InputError(f"abc_smc: need 2 <= ess_target <= max_particles, got {ess_target} and {max_particles}")
    fixed_batch = None if batch is None else validate.integer("batch", batch, where="abc_smc", minimum=1,
                                                              maximum=MAX_PARTICLES)
    if scale is not None:
        scale = validate.finite_array("scale", scale, where="abc_smc", shape=(observed.size,))
        if np.any(scale <= 0):
            raise InputError(f"abc_smc: scale must be positive, got {scale.tolist()}")
    mapper = as_map(pool)
    rng = np.random.default_rng(validate.integer("seed", seed, where="abc_smc", minimum=0))
    t0 = time.perf_counter()
    # generation 0: the prior
    theta = prior.sample(rng, N)
    seeds = rng.integers(0, 2**63 - 1, N)
    summaries = _checked(_map_progress(mapper, simulator, list(zip(theta, seeds)), progress, "ABC-SMC gen 0"),
                         observed)
    good = [s is not None and np.all(np.isfinite(s)) for s in summaries]
    if not any(good):
        raise _all_failed(N, "the prior generation")
    scale = _robust_scale(summaries) if scale is None else np.asarray(scale, dtype=float)
    dist = _distances(summaries, observed, scale)
    sims_prev = _good(summaries)  # everything simulated in the last generation: the next scale
    part_summ = [s if ok else None for s, ok in zip(summaries, good)]
    n_sims = N
    n_failed = int(np.sum(~np.isfinite(dist)))
    w = np.where(np.isfinite(dist), 1.0, 0.0)
    w /= w.sum()
    res = ABCResult(theta, w, dist, epsilons=[float("inf")], ess=[1.0 / float(np.sum(w * w))], acceptance=[1.0],
                    scale=scale, history=[(theta.copy(), w.copy())], scales=[scale.copy()],
                    n_sims_per_generation=[N], n_particles=[N], eps_targets=[float("nan")], kernel=kernel)
    stop = ""
    for gen in range(1, int(n_generations) + 1):
        if adaptive_scale and gen > 1 and len(sims_prev) >= 2:
            scale = _robust_scale(sims_prev)
            dist = _distances(part_summ, observed, scale)
        target = _target(eps_target, scale)
        eps = float(np.quantile(dist[np.isfinite(dist)], alpha))
        if target is not None:
            eps = max(eps, target)
        if adaptive_population:
            N = _next_size(len(w), res.ess[-1], ess_target, max_particles)
        live = w > 0
        chol = _kernel_chol(kernel, theta, w, dist, eps)
        new_t, new_d, new_s, sims_gen, tried = [], [], [], [], 0
        n_sims_gen = 0
        bar = None
        if progress:
            from tqdm.auto import tqdm

            bar = tqdm(total=N, desc=f"ABC-SMC gen {gen} eps={eps:.3g}")
        collapsed = budget = False
        while len(new_t) < N:
            if max_sims is not None and n_sims >= max_sims:
                budget = True
                break
            batch = fixed_batch or _batch_size(N - len(new_t), len(new_t), tried, res.acceptance[-1], N)
            if max_sims is not None:
                batch = min(batch, max_sims - n_sims)
            idx = rng.choice(len(w), batch, p=w)
            prop = theta[idx] + np.einsum("bij,bj->bi", chol[idx], rng.standard_normal((batch, theta.shape[1])))
            sim_seeds = rng.integers(0, 2**63 - 1, batch)
            inside = np.array([np.isfinite(prior.logpdf(p)) for p in prop])
            tasks = [(p, s) for p, s, ok in zip(prop, sim_seeds, inside) if ok]
            out = _checked(mapper(simulator, tasks), observed) if tasks else []
            sims_gen.extend(_good(out))
            d = np.full(batch, np.inf)
            d[inside] = _distances(out, observed, scale)
            summ = [None] * batch
            for i, o in zip(np.flatnonzero(inside), out):
                summ[i] = o
            n_sims += len(tasks)
            n_sims_gen += len(tasks)
            n_failed += int(np.sum(inside)) - int(np.sum(np.isfinite(d)))
            for i in range(batch):  # in order, up to the generation's last acceptance
                tried += 1
                if d[i] <= eps:
                    new_t.append(prop[i])
                    new_d.append(d[i])
                    new_s.append(summ[i])
                    if bar is not None:
                        bar.update(1)
                    if len(new_t) == N:
                        break
            if len(new_t) / tried < min_acceptance and tried >= 5 * N:
                collapsed = True
                break
        if bar is not None:
            bar.close()
        if len(new_t) < N:  # keep the last complete generation
            stop = (f"generation {gen}: acceptance {len(new_t)}/{tried} fell below min_acceptance={min_acceptance} "
                    f"at epsilon {eps:.4g}" if collapsed else
                    f"generation {gen}: the simulation budget max_sims={max_sims} ran out at epsilon {eps:.4g}")
            break
        new_t = np.array(new_t)
        log_prior = np.array([prior.logpdf(p) for p in new_t])
        log_w = log_prior - _kernel_logpdf(new_t, theta[live], np.log(w[live]), chol[live])
        w = np.exp(log_w - logsumexp(log_w))
        theta, dist, part_summ, sims_prev = new_t, np.array(new_d), new_s, sims_gen
        res.epsilons.append(eps)
        res.eps_targets.append(float("nan") if target is None else target)
        res.ess.append(1.0 / float(np.sum(w * w)))
        res.acceptance.append(N / tried)
        res.history.append((theta.copy(), w.copy()))
        res.scales.append(scale.copy())
        res.n_sims_per_generation.append(n_sims_gen)
        res.n_particles.append(N)
        res.n_generations_done = gen
        if target is not None and eps <= target:
            res.reached_eps_target = True
            break
    if stop:  # the last generation's distances and scale, not the unfinished one's
        scale = res.scales[-1]
        dist = _distances(part_summ, observed, scale)
    res.particles, res.weights, res.distances = theta, w, dist
    res.n_sims, res.n_failed = n_sims, n_failed
    res.scale = scale
    res.runtime_s = time.perf_counter() - t0
    if stop:
        res.stopped_early = True
        res.stop_reason = (f"stopped after {res.n_generations_done} of {int(n_generations)} generations: {stop}; "
                           "the result is the last complete generation")
        if warn:
            warnings.warn(f"abc_smc {res.stop_reason}", ABCEarlyStopWarning, stacklevel=2)
    elif res.reached_eps_target:
        res.stop_reason = (f"reached eps_target {res.eps_targets[-1]:.4g} at generation {res.n_generations_done} "
                           f"of at most {int(n_generations)}")
    else:
        res.stop_reason = f"completed all {int(n_generations)} generations"
    return res
