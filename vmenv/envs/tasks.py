"""Tasks: what an environment rewards, vectorised over a batch of tissues.

A task adds the observable groups it needs (``extra``), draws its per-episode targets at
reset from the environment's random generator, and turns observations into rewards and
success flags.  Everything it reads is gauge invariant.
"""

from __future__ import annotations

import numpy as np


class Task:
    """Base class: ``extra`` observable groups, per-episode targets, vectorised rewards."""

    extra: tuple = ()

    def allocate(self, n, core):
        self.n = n

    def reset_target(self, b, rng, core):
        pass

    def reward(self, obs, cost, core):
        raise NotImplementedError


def _finite_positive(name, v):
    if not (np.isfinite(v) and v > 0):
        raise ValueError(f"{name} must be finite and > 0, got {v!r}")
    return float(v)


class ShapeTarget(Task):
    """Reward ``-|q - target_q| / scale - action cost``; success when ``|q - target_q| < tolerance``."""

    extra = ("shape",)

    def __init__(self, target_q=3.9, tolerance=0.005, scale=0.05):
        self.target_q = _finite_positive("target_q", target_q)
        self.tolerance = _finite_positive("tolerance", tolerance)
        self.scale = _finite_positive("scale", scale)

    def allocate(self, n, core):
        super().allocate(n, core)
        self.iq = core.layout.names.index("q_mean")

    def reward(self, obs, cost, core):
        err = np.abs(obs[:, self.iq] - self.target_q)
        return -err / self.scale - cost, err < self.tolerance


class Pattern(Task):
    """Reach a pattern of group-mean relative pressures.

    ``target`` gives the wanted mean dP of each group (units K_A A); it is made consistent
    with <dP_c> = 0 at reset by removing its cell-count-weighted mean.  Error
    ``e = sqrt(sum_g w_g (dP_g - target_g)^2)`` with w_g the fraction of cells in group g;
    reward ``-e / scale - action cost``; success when ``e < tolerance``.
    """

    extra = ("groups",)

    def __init__(self, target=(-0.1, 0.1), tolerance=0.01, scale=0.05):
        self.target = np.asarray(target, dtype=np.float64).ravel()
        if not np.all(np.isfinite(self.target)):
            raise ValueError(f"target must be finite, got {target!r}")
        self.tolerance = _finite_positive("tolerance", tolerance)
        self.scale = _finite_positive("scale", scale)

    def allocate(self, n, core):
        super().allocate(n, core)
        g = core.scene.n_groups
        if self.target.size != g:
            raise ValueError(f"target has {self.target.size} entries; the scene has {g} groups")
        self.ig = np.array([core.layout.names.index(f"dP_group_{k}") for k in range(g)])
        self.weights = np.full((n, g), 1.0 / g)
        self.targets = np.zeros((n, g))

    def reset_target(self, b, rng, core):
        g = core.scene.n_groups
        w = np.bincount(core.batch.groups[b], minlength=g) / core.batch.groups.shape[1]
        self.weights[b] = w
        self.targets[b] = self.target - np.sum(w * self.target)

    def reward(self, obs, cost, core):
        d = obs[:, self.ig] - self.targets
        err = np.sqrt(np.sum(self.weights * d * d, axis=1))
        return -err / self.scale - cost, err < self.tolerance


class Matching(Task):
    """Reach the observation produced by a hidden parameter set.

    At reset, hidden per-group offsets ``d kappa_g ~ U(-hidden_kappa, hidden_kappa)`` of log K_A
    and ``d B_g ~ U(-hidden_B, hidden_B) b_scale`` of B = K_A A0 are drawn; the hidden tissue
    (same start, those parameters) is run for ``settle_steps`` control steps and its
    observation is the target.  Reward ``-sqrt(mean(((obs - target) / scale)^2))`` (no action
    cost: minus the distance); success when it is below ``tolerance``.
    """

    def __init__(self, hidden_kappa=0.4, hidden_B=0.3, settle_steps=40, tolerance=0.05):
        self.hidden_kappa = _finite_positive("hidden_kappa", hidden_kappa)
        self.hidden_B = _finite_positive("hidden_B", hidden_B)
        if int(settle_steps) != settle_steps or settle_steps < 0:
            raise ValueError(f"settle_steps must be an integer >= 0, got {settle_steps!r}")
        self.settle_steps = int(settle_steps)
        self.tolerance = _finite_positive("tolerance", tolerance)
        self.attempts = 10

    def allocate(self, n, core):
        super().allocate(n, core)
        self.targets = np.zeros((n, len(core.layout)))
        self.scale = core.layout.scale

    def hidden_tissue(self, b, rng, core):
        g = core.scene.n_groups
        t = core.batch.tissue(b)
        groups = core.batch.groups[b]
        dk = rng.uniform(-self.hidden_kappa, self.hidden_kappa, g)
        db = rng.uniform(-self.hidden_B, self.hidden_B, g) * core.b_scale[b]
        ka = t.K_A * np.exp(dk[groups])
        B = t.K_A * t.A0 + db[groups]
        return t.replace(K_A=ka, A0=B / ka), groups

    def reset_target(self, b, rng, core):
        from ..errors import SimulationError

        for attempt in range(self.attempts):
            hidden, groups = self.hidden_tissue(b, rng, core)
            try:
                stats = core.simulate_stats(hidden, groups, self.settle_steps)
            except SimulationError as exc:
                last = exc
                continue  # a hidden set whose tissue breaks down is no target: draw again
            self.targets[b] = core.layout.select(stats)
            return
        raise SimulationError(f"Matching: {self.attempts} hidden parameter draws all failed ({last})")

    def reward(self, obs, cost, core):
        d = (obs - self.targets) / self.scale
        dist = np.sqrt(np.mean(d * d, axis=1))
        return -dist, dist < self.tolerance


TASKS = {"shape_target": ShapeTarget, "pattern": Pattern, "matching": Matching}
