"""Layer 4, physics: energy and forces (:mod:`vmenv.physics.energy`), observables
(:mod:`vmenv.physics.observables`), the gauge (:mod:`vmenv.physics.gauge`) and the Hessian
(:mod:`vmenv.physics.hessian`) of a tissue at one state.

May import: ``vmenv.geometry``, ``vmenv.tissue``, ``vmenv.kernels``, ``vmenv.errors``.
"""
