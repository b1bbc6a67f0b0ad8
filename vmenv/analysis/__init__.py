"""Layer 6, analysis: studies built on runs of the engine: the parameter degeneracy (gauge
pressure) of :mod:`vmenv.analysis.degeneracy` and the rigidity transition of
:mod:`vmenv.analysis.rigidity`.

May import: ``vmenv.dynamics`` and everything below it; not ``vmenv.data`` or the faces.
"""
