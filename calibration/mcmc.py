"""emcee driver: several independent ensembles, HDF5 persistence, exact resume, pools.

Each ensemble is an :class:`emcee.EnsembleSampler` with its own seed; R-hat is computed
between ensembles (walkers of one ensemble are not independent chains).  With ``backend=``
a path, ensemble ``i`` lives in the HDF5 group ``ensemble_i``; emcee stores the random
state after every step, so a run stopped at any point (Ctrl-C, a killed job) and started
again with the same call continues exactly where the file ends and gives the same chain as
an uninterrupted run.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import socket
import time
import warnings
from dataclasses import dataclass
from pathlib import Path

import emcee
import h5py
import numpy as np

from vmenv.data import safefile
from vmenv.data.atomic import pid_alive
from vmenv import validate
from vmenv.errors import InputError

from .likelihood import ForwardModelWarning, Posterior
from .parallel import as_pool

__all__ = ["EmceeRun", "run_ensembles", "initial_ball", "initial_from_prior", "load_run", "GaussianIndependenceMove",
           "BackendLock", "posterior_fingerprint", "BACKEND_FORMAT"]


class _WriterBackend(emcee.backends.HDFBackend):
    """emcee's HDF5 backend, but opening the file waits (up to ``wait_s``) for a reader that
    holds an HDF5 lock instead of failing at once with ``BlockingIOError: unable to lock
    file``: emcee opens the file at every step, and ``HDFBackend.initialized`` would even
    take the error for an empty file (and the run would start afresh)."""

    wait_s = 30.0
    # steps are written in batches, at most this many seconds apart: emcee opens the file
    # and checks it at every step otherwise (about 10 ms a step, 40% of a 16-cell demo's
    # sampling time); a run killed between two writes resumes from the last one written
    flush_s = 2.0

    def save_step(self, state, accepted):
        pending = self.__dict__.setdefault("_pending", [])
        if not pending:
            self._last_flush = time.monotonic()
        pending.append((state.coords.copy(), state.log_prob.copy(),
                        None if state.blobs is None else np.array(state.blobs), np.array(accepted),
                        state.random_state))
        if time.monotonic() - self._last_flush >= self.flush_s:
            self.flush()

    def flush(self):
        """Write the buffered steps in one go (checked as emcee checks each step)."""
        pending = self.__dict__.get("_pending")
        if not pending:
            return
        coords, log_prob, blobs, accepted, rstate = pending[0]
        self._check(emcee.State(coords, log_prob=log_prob, blobs=blobs, random_state=rstate), accepted)
        with self.open("a") as f:
            g = f[self.name]
            it = int(g.attrs["iteration"])
            n = len(pending)
            g["chain"][it:it + n] = np.array([p[0] for p in pending])
            g["log_prob"][it:it + n] = np.array([p[1] for p in pending])
            if pending[0][2] is not None:
                g["blobs"][it:it + n] = np.array([p[2] for p in pending])
            g["accepted"][:] += np.sum([p[3] for p in pending], axis=0)
            for i, v in enumerate(pending[-1][4]):
                g.attrs[f"random_state_{i}"] = v
            g.attrs["iteration"] = it + n
        pending.clear()

    def open(self, mode="r"):
        if mode != "r":  # HDF5 crashes the process after a failed write: never let it meet a full disk
            from vmenv.data.atomic import ensure_room

            ensure_room(self.filename, 1 << 16)
        t_end = time.monotonic() + self.wait_s
        delay = 0.01
        while True:
            try:
                return super().open(mode)
            except BlockingIOError:
                if time.monotonic() > t_end:
                    raise
                time.sleep(delay)
                delay = min(2 * delay, 0.5)


class _ReaderBackend(emcee.backends.HDFBackend):
    """Read-only view of a run's HDF5 file that takes no HDF5 file lock (h5py
    ``locking=False``), so reading a run that is sampling never stops it."""

    def __init__(self, filename, name):
        super().__init__(filename, name=name, read_only=True)

    def open(self, mode="r"):
        if mode != "r":
            raise RuntimeError("a run opened for reading cannot be changed")
        f = h5py.File(self.filename, "r", locking=False)
        if not self.dtype_set and self.name in f:
            g = f[self.name]
            if "chain" in g:
                self.dtype = g["chain"].dtype
                self.dtype_set = True
        return f


class GaussianIndependenceMove(emcee.moves.MHMove):
    """Metropolis-Hastings independence proposal ``x' ~ N(mean, cov)`` (exact for any target:
    the acceptance carries ``q(x) / q(x')``).

    Useful in gauge-fixed coordinates, where the posterior is compact and near Gaussian and
    its Laplace approximation is a good proposal; without gauge fixing the Hessian is
    singular along the orbit and no such proposal exists.  Draws come from emcee's own
    random state, so runs stay reproducible and resumable.
    """

    def __init__(self, mean, cov):
        self.mean = np.asarray(mean, dtype=float)
        self.chol = np.linalg.cholesky(np.asarray(cov, dtype=float))
        super().__init__(self._propose, ndim=self.mean.size)

    def _logq(self, x):
        z = np.linalg.solve(self.chol, (x - self.mean).T)
        return -0.5 * np.sum(z * z, axis=0)

    def _propose(self, x0, random):
        x1 = self.mean + random.randn(*x0.shape) @ self.chol.T
        return x1, self._logq(x0) - self._logq(x1)


@dataclass
class EmceeRun:
    """Chains of ``n_ens`` ensembles.

    chains : (n_ens, n_steps, n_walkers, ndim) ; log_prob : (n_ens, n_steps, n_walkers) ;
    failed : (n_ens, n_steps, n_walkers) the failure blob of each walker's current state
    (a failed proposal has log-probability -inf and is never accepted, so this stays 0:
    the failures are ``n_failed``) ; acceptance : (n_ens,) mean acceptance fraction ;
    runtime_s : wall time spent sampling in this call ; names : parameter names ;
    n_evaluations, n_failed : log-probability evaluations made by the steps of this call
    (one per walker per step, wherever a pool ran them) and how many of them returned the
    failure flag (a forward run that failed; counted as -inf).
    """

    chains: np.ndarray
    log_prob: np.ndarray
    failed: np.ndarray
    acceptance: np.ndarray
    runtime_s: float
    names: list
    seed: int | None = None
    n_evaluations: int = 0
    n_failed: int = 0
    complete: bool = True  # False for a run read back (load_run) whose writer has not finished or died

    @property
    def n_ensembles(self):
        return self.chains.shape[0]

    def failure_summary(self, label="emcee"):
        """One line saying how many evaluations failed and what that means."""
        n, total = self.n_failed, self.n_evaluations
        return (f"{label} run: {n:,} of {total:,} likelihood evaluations ({100 * n / max(total, 1):.2g}%) hit a "
                f"forward-model failure and counted as -inf: proposals the engine could not simulate "
                f"(the mesh became invalid or the step size underflowed), so they were rejected")

    @property
    def n_steps(self):
        return self.chains.shape[1]

    def samples(self, burn=0, thin=1):
        """Draws per ensemble ``(n_ens, n_draws, ndim)``, step-major (all walkers of a
        step, then the next step), after discarding ``burn`` steps."""
        c = self.chains[:, burn::thin]
        return c.reshape(c.shape[0], -1, c.shape[-1])

    def flat(self, burn=0, thin=1):
        s = self.samples(burn, thin)
        return s.reshape(-1, s.shape[-1])

    def autocorr_time(self, burn=0):
        """emcee's integrated autocorrelation time per ensemble and parameter, without its
        "chain is shorter than 50 tau" check (``tol=0``): compare with ``n_steps - burn``
        yourself, e.g. :func:`calibration.diagnostics.chain_length_check`."""
        return np.array([emcee.autocorr.integrated_time(c[burn:], tol=0) for c in self.chains])


def initial_ball(center, scale, n_ensembles, n_walkers, seed):
    """Walkers ``center + scale * N(0, 1)``, one independent draw per ensemble."""
    center = np.asarray(center, dtype=float)
    scale = np.broadcast_to(np.asarray(scale, dtype=float), center.shape)
    rng = np.random.default_rng(seed)
    return center + scale * rng.standard_normal((n_ensembles, n_walkers, center.size))


def initial_from_prior(prior, n_ensembles, n_walkers, seed, *, posterior=None, max_draws=None):
    """Walkers drawn from the prior.

    With ``posterior``, every draw is evaluated and a draw whose log-probability is -inf is
    replaced by a new prior draw (up to ``max_draws`` draws in all, default 10 x the number
    of walkers).  The two reasons are told apart and counted: outside the support (the
    prior density or the parameterisation's domain, e.g. ``K_A <= 0``) and forward-model
    failure (the engine could not simulate the draw); if not enough walkers can be placed,
    the ValueError gives both counts.  Returns the array ``(n_ensembles, n_walkers, ndim)``;
    with ``posterior`` also a dict ``{"n_draws", "outside_support", "forward_failed"}``.
    """
    rng = np.random.default_rng(seed)
    n = n_ensembles * n_walkers
    if posterior is None:
        return prior.sample(rng, n).reshape(n_ensembles, n_walkers, -1)
    max_draws = 10 * n if max_draws is None else int(max_draws)
    post = posterior.silenced() if isinstance(posterior, Posterior) else posterior
    kept, outside, failed, drawn = [], 0, 0, 0
    while len(kept) < n and drawn < max_draws:
        for th in prior.sample(rng, min(n - len(kept), max_draws - drawn)):
            drawn += 1
            lp, bad = post(th)
            if np.isfinite(lp):
                kept.append(th)
            elif bad:
                failed += 1
            else:
                outside += 1
    stats = {"n_draws": drawn, "outside_support": outside, "forward_failed": failed}
    if len(kept) < n:
        raise InputError(f"placed only {len(kept)} of {n} walkers from {drawn} prior draws: {outside} were outside "
                         f"the support (prior density or parameter domain) and {failed} hit a forward-model "
                         "failure (the engine could not simulate them); narrow the prior or raise max_draws")
    return np.array(kept).reshape(n_ensembles, n_walkers, -1), stats


MAX_STEPS = 10_000_000  # steps per ensemble: each is n_walkers forward simulations


def _check(initial, n_steps, names):
    try:
        x = np.asarray(initial, dtype=float)
    except (TypeError, ValueError):
        raise InputError("run_ensembles: initial must be an array of shape (n_ensembles, n_walkers, ndim) of "
                         "numbers") from None
    if x.ndim != 3:
        raise InputError(f"initial must have shape (n_ensembles, n_walkers, ndim), got {x.shape}")
    n_ens, n_walk, ndim = x.shape
    if n_ens < 1 or ndim < 1:
        raise InputError(f"run_ensembles: initial has shape {x.shape}: it needs at least 1 ensemble and 1 "
                         "parameter (an empty run would look like a finished one)")
    if names is not None and len(names) != ndim:
        raise InputError(f"initial has ndim={ndim} but {len(names)} parameter names were given")
    if n_walk < 2 * ndim:
        raise InputError(f"n_walkers={n_walk} is fewer than 2 x ndim = {2 * ndim}; the ensemble would "
                         "not span the parameter space")
    if not np.all(np.isfinite(x)):
        raise InputError("initial positions contain NaN or inf")
    validate.integer("n_steps", n_steps, where="run_ensembles", minimum=1, maximum=MAX_STEPS)
    return x


def _initial_state(log_prob_fn, x, rstate, k):
    lp = np.empty(x.shape[0])
    blobs = np.empty(x.shape[0])
    for w, th in enumerate(x):
        lp[w], blobs[w] = log_prob_fn(th)
    bad = np.flatnonzero(~np.isfinite(lp))
    if bad.size:
        failed = bad[blobs[bad] != 0]
        outside = bad[blobs[bad] == 0]
        first = int(bad[0])
        why = "a forward-model failure" if blobs[first] else "outside the support"
        raise InputError(f"ensemble {k}: initial walker {first} at {np.round(x[first], 5).tolist()} has "
                         f"log-probability {lp[first]} ({why}); of {x.shape[0]} walkers, {outside.size} are outside "
                         f"the support (prior density or parameter domain) and {failed.size} hit a forward-model "
                         "failure (the engine could not simulate them)")
    return emcee.State(x, log_prob=lp, blobs=blobs, random_state=rstate)


def _ensemble_seeds(seed, n):
    ss = np.random.SeedSequence(validate.integer("seed", seed, where="run_ensembles", minimum=0))
    return [int(s.generate_state(1)[0]) for s in ss.spawn(n)]


def run_ensembles(log_prob_fn, initial, n_steps, *, seed, backend=None, pool=None, progress=True, moves=None,
                  names=None, label=None, warn_failures=True):
    """Run ``n_ens`` independent emcee ensembles for ``n_steps`` steps each.

    Parameters
    ----------
    log_prob_fn : callable ``theta -> (log_prob, failed)``
        E.g. a :class:`calibration.likelihood.Posterior`.
    initial : (n_ens, n_walkers, ndim) starting positions (ignored for an ensemble whose
        backend already holds steps).
    n_steps : total number of steps per ensemble (including those already in the backend).
    seed : int
        Seeds every ensemble's random state (independent streams).
    backend : path or None
        HDF5 file for persistence and resume.
    pool : None, a multiprocessing Pool / Executor, or a dask.distributed Client.
    progress : show a tqdm progress bar per ensemble.
    moves : emcee moves (default: the stretch move).
    label : name of the run in the progress bars and the failure summary.
    warn_failures : after the run, one :class:`~calibration.likelihood.ForwardModelWarning`
        with :meth:`EmceeRun.failure_summary` if any evaluation failed (False: the caller
        reports ``run.n_failed`` itself).  Failures are counted from the flags the
        evaluations return, so the total covers every worker of a pool; a
        :class:`~calibration.likelihood.Posterior` is run :meth:`silenced
        <calibration.likelihood.Posterior.silenced>`, without its warning per failure.

    Returns
    -------
    EmceeRun

    Raises
    ------
    ValueError
        Before any sampling: bad shapes, fewer walkers than 2 x ndim, non-finite starts,
        starts outside the prior support, or a backend made with other settings.
    """
    x = _check(initial, n_steps, names)
    if backend is None:
        return _run_ensembles(log_prob_fn, x, int(n_steps), seed, None, pool, progress, moves, names, label,
                              warn_failures)
    path = Path(backend)
    with BackendLock(path):
        fingerprint = posterior_fingerprint(log_prob_fn)
        if _check_backend_file(path):
            _check_fingerprint(path, fingerprint)
        run = _run_ensembles(log_prob_fn, x, int(n_steps), seed, path, pool, progress, moves, names, label,
                             warn_failures, lambda: _mark_running(path, int(n_steps), fingerprint))
        _mark_complete(path, int(n_steps))
    return run


def _run_ensembles(log_prob_fn, x, n_steps, seed, path, pool, progress, moves, names, label, warn_failures,
                   before_first_step=None):
    n_ens, n_walk, ndim = x.shape
    if isinstance(log_prob_fn, Posterior):
        log_prob_fn = log_prob_fn.silenced()
    seeds = _ensemble_seeds(seed, n_ens)
    backends = [_backend(path, k, n_walk, ndim, seeds[k]) for k in range(n_ens)]
    # every check and every initial log-probability happens before the first step
    starts = []
    for k in range(n_ens):
        if _iteration(backends[k]) == 0:
            rstate = np.random.RandomState(seeds[k]).get_state()
            starts.append(_initial_state(log_prob_fn, x[k], rstate, k))
        else:
            starts.append(None)
    if before_first_step is not None:
        before_first_step()
    mapper = _CountingMap(as_pool(pool))
    t0 = time.perf_counter()
    for k in range(n_ens):
        be = backends[k]
        remaining = n_steps - _iteration(be)
        if remaining <= 0:
            continue
        sampler = emcee.EnsembleSampler(n_walk, ndim, log_prob_fn, pool=mapper, moves=moves, backend=be)
        bar = {"desc": f"{label + ': ' if label else ''}ensemble {k + 1}/{n_ens}"}
        try:
            if starts[k] is None:
                sampler.run_mcmc(None, remaining, progress=progress, progress_kwargs=bar)
            else:
                be.reset(n_walk, ndim)
                _tag(path, k, seeds[k])
                sampler.run_mcmc(starts[k], remaining, progress=progress, progress_kwargs=bar)
        finally:  # also on Ctrl-C: every step sampled is on disk
            if isinstance(be, _WriterBackend):
                be.flush()
    runtime = time.perf_counter() - t0
    run = _collect(backends, n_steps, names or [f"x{i}" for i in range(ndim)], runtime, seed)
    run.n_evaluations, run.n_failed = mapper.n_evaluations, mapper.n_failed
    if warn_failures and run.n_failed:
        warnings.warn(run.failure_summary(label or "emcee"), ForwardModelWarning, stacklevel=2)
    return run


class _CountingMap:
    """The pool's ``map`` (or the built-in one), counting here, in the calling process, the
    evaluations and the failure flags they return ``(log_prob, failed)``: a counter inside
    the log-probability function would count in each worker alone, and emcee keeps the blob
    of accepted states only."""

    def __init__(self, pool):
        self.pool = pool
        self.n_evaluations = 0
        self.n_failed = 0

    def map(self, fn, items):
        out = list(map(fn, items) if self.pool is None else self.pool.map(fn, items))
        self.n_evaluations += len(out)
        self.n_failed += sum(1 for r in out
                             if isinstance(r, (tuple, list)) and len(r) > 1 and np.ndim(r[1]) == 0 and r[1])
        return out


BACKEND_FORMAT = "vmcal-emcee-backend"
_COUNTERS = {"n_failed", "n_calls", "n_evals", "warn"}  # state of an evaluator, not of the posterior


def _feed(h, obj, seen, depth=0):
    """Feed a canonical description of ``obj`` (values, not addresses) to the hash ``h``."""
    if depth > 30:
        h.update(b"<deep>")
        return
    if obj is None or isinstance(obj, (bool, int, float, complex, str, bytes)):
        h.update(f"{type(obj).__name__}:{obj!r};".encode())
        return
    if isinstance(obj, (np.ndarray, np.generic)):
        a = np.ascontiguousarray(obj)
        h.update(f"nd:{a.dtype.str}:{a.shape};".encode())
        h.update(a.tobytes() if a.dtype.kind != "O" else repr(a.tolist()).encode())
        return
    if isinstance(obj, (list, tuple)):
        h.update(b"[")
        for x in obj:
            _feed(h, x, seen, depth + 1)
        h.update(b"]")
        return
    if isinstance(obj, dict):
        h.update(b"{")
        for key in sorted(obj, key=str):
            h.update(f"{key!s}=".encode())
            _feed(h, obj[key], seen, depth + 1)
        h.update(b"}")
        return
    if id(obj) in seen:
        h.update(b"<seen>")
        return
    seen.add(id(obj))
    import vmenv

    if isinstance(obj, vmenv.Tissue):
        try:
            _feed(h, vmenv.io.tissue_arrays(obj), seen, depth + 1)
            return
        except ValueError:
            pass
    h.update(f"<{type(obj).__module__}.{type(obj).__qualname__}>".encode())
    if callable(obj) and not hasattr(obj, "__dict__"):
        h.update(getattr(obj, "__qualname__", "").encode())
        return
    attrs = {k: v for k, v in getattr(obj, "__dict__", {}).items() if not k.startswith("_") and k not in _COUNTERS}
    _feed(h, attrs, seen, depth + 1)


def _digest(*objs):
    h = hashlib.sha256()
    seen = set()
    for o in objs:
        _feed(h, o, seen)
    return h.hexdigest()[:16]


def posterior_fingerprint(log_prob_fn):
    """Hashes of what defines a :class:`~calibration.likelihood.Posterior`, by part: ``data``
    (the observed frames or summaries, times, initial tissue), ``sigma``, ``parameterisation``,
    ``prior`` and ``model`` (the forward model's settings and the likelihood's others); None
    for another callable (nothing to compare)."""
    if not isinstance(log_prob_fn, Posterior):
        return None
    ll = log_prob_fn.loglike
    model = getattr(ll, "model", None)
    data_keys = ("frames", "observed", "groups")
    def settings(obj, *skip):
        return {k: v for k, v in vars(obj).items() if k not in skip and not k.startswith("_") and k not in _COUNTERS}

    prior = settings(log_prob_fn.prior, "param")
    model_attrs = settings(model, "tissue0", "times") if model is not None else {}
    other = settings(ll, *data_keys, "sigma", "model")
    return {
        "data": _digest([getattr(ll, k, None) for k in data_keys], getattr(model, "times", None),
                        getattr(model, "tissue0", None)),
        "sigma": _digest(getattr(ll, "sigma", None)),
        "parameterisation": _digest(log_prob_fn.param),
        "prior": _digest(type(log_prob_fn.prior).__qualname__, prior),
        "model": _digest(type(ll).__qualname__, type(model).__qualname__, model_attrs, other),
    }


def _check_backend_file(path: Path):
    """Refuse, before anything is written, a file that is not a backend of ours (it stays as it was)."""
    if not (path.exists() or path.is_symlink()):
        return False
    safefile.regular_file(path)
    if not h5py.is_hdf5(path):
        raise InputError(f"{path}: not an HDF5 file; refusing to use it as an emcee backend (it is left as it was)")
    safefile.check_hdf5(path)
    with safefile.open_unlocked(h5py.File, path) as f:
        fmt = f.attrs.get("format")
        if isinstance(fmt, bytes):
            fmt = fmt.decode(errors="replace")
        if fmt != BACKEND_FORMAT:
            raise InputError(f"{path}: not a vmcal backend (attribute format={fmt!r}, expected {BACKEND_FORMAT!r}); "
                             "refusing to write to it (it is left as it was); give a new file")
    return True


def _check_fingerprint(path: Path, fingerprint):
    """Refuse to resume a backend against another posterior (nothing is written)."""
    if fingerprint is None:
        return
    with safefile.open_unlocked(h5py.File, path) as f:
        stored = f.attrs.get("vmcal_fingerprint")
        if stored is None or not any(g.startswith("ensemble_") for g in f):
            return
    try:
        old = json.loads(stored)
    except (TypeError, ValueError):
        raise InputError(f"{path}: its posterior fingerprint is damaged; use another file to start afresh") from None
    differ = sorted(k for k in set(old) | set(fingerprint) if old.get(k) != fingerprint.get(k))
    if differ:
        raise InputError(f"{path}: holds a run of another posterior (its {', '.join(differ)} differ from this "
                         "run's); resuming would mix two problems. Use another file to start afresh")


class BackendLock:
    """One writer per backend: ``PATH.lock`` made with O_CREAT|O_EXCL holds the writer's pid
    and host; a lock whose process is dead (same host) is stale and taken over."""

    def __init__(self, path):
        self.path = Path(path)
        self.lock = self.path.with_name(self.path.name + ".lock")
        self._held = False

    def _holder(self):
        try:
            pid, host = self.lock.read_text().split()[:2]
            return int(pid), host
        except (OSError, ValueError):
            return None, None

    def acquire(self):
        for _ in range(3):
            try:
                fd = os.open(self.lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
            except FileExistsError:
                pid, host = self._holder()
                if pid is not None and host == socket.gethostname() and not pid_alive(pid):
                    with contextlib.suppress(FileNotFoundError):
                        self.lock.unlink()  # stale: its writer died
                    continue
                if pid is None:  # being written this instant, or damaged: look again
                    time.sleep(0.05)
                    pid, host = self._holder()
                    if pid is None:
                        raise InputError(f"{self.path}: its lock file {self.lock} is damaged; remove it if no run "
                                         "uses this backend") from None
                    continue
                raise InputError(f"{self.path}: another run (pid {pid} on {host}) is writing this backend; wait for it "
                                 f"to end, or remove {self.lock} if no run uses it") from None
            with os.fdopen(fd, "w") as f:
                f.write(f"{os.getpid()} {socket.gethostname()}\n")
            self._held = True
            return self
        raise InputError(f"{self.path}: could not take its lock file {self.lock}")

    def release(self):
        if self._held:
            with contextlib.suppress(FileNotFoundError):
                self.lock.unlink()
            self._held = False

    def __enter__(self):
        return self.acquire()

    def __exit__(self, *exc):
        self.release()
        return False



def _mark_running(path: Path, n_steps, fingerprint):
    """Create the backend file (or mark an existing one) as running towards ``n_steps``, before its first step."""
    with h5py.File(path, "a") as f:
        f.attrs["format"] = BACKEND_FORMAT
        f.attrs["vmcal_complete"] = 0
        f.attrs["vmcal_n_steps"] = int(n_steps)
        if fingerprint is not None:
            f.attrs["vmcal_fingerprint"] = json.dumps(fingerprint, sort_keys=True)


def _mark_complete(path: Path, n_steps):
    with h5py.File(path, "a") as f:
        f.attrs["vmcal_n_steps"] = int(n_steps)
        f.attrs["vmcal_complete"] = 1


def _backend(path, k, n_walk, ndim, seed):
    if path is None:
        be = emcee.backends.Backend()
        be.reset(n_walk, ndim)
        return be
    be = _WriterBackend(str(path), name=f"ensemble_{k}")
    if _iteration(be) > 0:
        if be.shape != (n_walk, ndim):
            raise InputError(f"{path}: ensemble_{k} holds {be.shape} (walkers, ndim); this run has "
                             f"({n_walk}, {ndim}). Use another file to start afresh.")
        with h5py.File(path, "r") as f:
            stored = f[f"ensemble_{k}"].attrs.get("vmcal_seed")
        if stored is not None and int(stored) != seed:
            raise InputError(f"{path}: ensemble_{k} was started with another seed; use the same seed to "
                             "resume or another file to start afresh")
    return be


def _iteration(be):
    return be.iteration if be.initialized else 0


def _tag(path, k, seed):
    if path is None:
        return
    with h5py.File(path, "a") as f:
        f[f"ensemble_{k}"].attrs["vmcal_seed"] = seed


def _collect(backends, n_steps, names, runtime, seed):
    chains, lps, failed, acc = [], [], [], []
    for be in backends:
        it = be.iteration
        if it < n_steps:
            raise RuntimeError(f"backend holds {it} steps, expected {n_steps}")
        chains.append(be.get_chain()[:n_steps])
        lps.append(be.get_log_prob()[:n_steps])
        b = be.get_blobs()
        failed.append(np.zeros(lps[-1].shape) if b is None else np.asarray(b, dtype=float)[:n_steps])
        acc.append(float(np.mean(be.accepted / max(it, 1))))
    return EmceeRun(np.array(chains), np.array(lps), np.array(failed), np.array(acc), runtime, list(names), seed)


def load_run(path, names=None, *, retries=20):
    """Read every ``ensemble_*`` group of an HDF5 file written by :func:`run_ensembles`.

    Safe while the run is sampling: the file is opened without HDF5 file locks (h5py
    ``locking=False``), so the writer is never blocked, and the steps read are the first
    ``n`` every ensemble holds.  A read that meets the writer half-way through a step
    (an HDF5 error) is retried up to ``retries`` times.  ``complete`` of the result is True
    only if the writer finished every step it was asked for (not for a run still sampling,
    or whose writer died).  A file that is not a backend of ours, or points outside itself
    (:func:`vmenv.data.safefile.check_hdf5`), is refused with an InputError."""
    path = Path(path)
    safefile.regular_file(path)
    if not h5py.is_hdf5(path):
        raise InputError(f"{path}: not an HDF5 file, so not a run written by run_ensembles")
    safefile.check_hdf5(path)
    for attempt in range(retries + 1):
        try:
            with safefile.open_unlocked(h5py.File, path) as f:
                groups = sorted((g for g in f if g.startswith("ensemble_") and g[9:].isdigit()),
                                key=lambda s: int(s.split("_")[1]))
                complete = int(f.attrs.get("vmcal_complete", 1 if "format" not in f.attrs else 0)) == 1
                target = int(f.attrs.get("vmcal_n_steps", 0))
            if not groups:
                raise InputError(f"{path}: no ensemble_* group; not a file written by run_ensembles")
            bes = [_ReaderBackend(str(path), g) for g in groups]
            n = min(be.iteration for be in bes)
            if n == 0:
                raise InputError(f"{path}: the run has not stored a step yet")
            ndim = bes[0].shape[1]
            run = _collect(bes, n, names or [f"x{i}" for i in range(ndim)], 0.0, None)
            run.complete = complete and n >= target and all(be.iteration == n for be in bes)
            return run
        except (OSError, KeyError, RuntimeError, AttributeError) as exc:  # the writer is mid-step
            if attempt == retries:
                raise InputError(f"{path}: could not read a consistent state of the run ({exc})") from exc
            time.sleep(0.05)
