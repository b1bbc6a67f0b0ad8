"""Layer 5, dynamics: the drivers that move a tissue in time: :func:`integrate` (explicit
methods in :mod:`vmenv.dynamics.integrate`, stiff ones in :mod:`vmenv.dynamics.stiff`),
:func:`relax` (FIRE), and the one step-control policy they share.

May import: ``vmenv.physics``, ``vmenv.geometry``, ``vmenv.tissue``, ``vmenv.kernels``,
``vmenv.errors``.
"""
