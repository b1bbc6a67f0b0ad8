"""Layer 6, data: tissues and trajectories in and out of files (:mod:`vmenv.data.io`), from
segmented images (:mod:`vmenv.data.segmentation`) and to pictures (:mod:`vmenv.data.render`).

May import: ``vmenv.dynamics`` and everything below it; not ``vmenv.analysis`` or the faces.
"""
