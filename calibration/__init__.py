"""calibration: Bayesian calibration of heterogeneous vertex models, gauge aware.

Modules: :mod:`.params` (parameterisations and priors), :mod:`.data` (data sets),
:mod:`.forward` (forward models, invariant summaries), :mod:`.likelihood` (Gaussian and
synthetic likelihoods, the posterior), :mod:`.mcmc` (emcee driver), :mod:`.abc` (ABC
rejection and SMC), :mod:`.regauge`, :mod:`.diagnostics`, :mod:`.sbc`, :mod:`.demo`.
"""
