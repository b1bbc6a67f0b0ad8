"""Cost of the per-step topology checks (due T1s and T2s; the border test of a free patch)
against one force evaluation at 1,600 cells: ``python -m benchmarks.topology_cost``."""
import time

import numpy as np

from vmenv import generate
from vmenv.kernels import stepper
t = generate.periodic_voronoi(1600, seed=1, lloyd=2)
d = t.dynamics(); x = t.vertices.copy(); out = np.empty_like(x)
mesh, params, scratch = d.kernel_tables()
def bench(f, n=2000):
    f(); t0 = time.perf_counter()
    for _ in range(n): f()
    return (time.perf_counter() - t0) / n
skip = np.zeros(t.n_edges, np.bool_); tri = np.flatnonzero(np.diff(t.topology.ptr) == 3)
cons = np.zeros(0, np.int64); vb = np.zeros((0, 2)); g = np.zeros((2, 2))
scene = (mesh, params, scratch, cons, vb, g, 1.0)
te = bench(lambda: stepper.velocity(x, out, scene))
t1 = bench(lambda: stepper._t1_due(scratch[0], 0.02, skip))
t2 = bench(lambda: stepper._event_due(scratch[0], scratch[1], 0.02, skip, tri, 0.01))
nv = t.n_vertices
print(f"1600 cells, {tri.size} triangles: one checked evaluation {te*1e9/nv:.1f} ns/vertex; "
      f"T1 check {t1*1e9/nv:.2f} ns/vertex; T1+T2 check {t2*1e9/nv:.2f} ns/vertex "
      f"({100*t2/te:.1f}% of one evaluation, {100*t2/(6*te):.1f}% of a dopri5 step)")

# the border test (issue 14): a free patch of 1,600 cells, every pair of border edges behind a
# bounding box, once per accepted step (the stage-7 evaluation), against that evaluation
from vmenv.kernels import mesh as km  # noqa: E402

p = generate.voronoi_patch(1600, seed=1, lloyd=2)
dp = p.dynamics(); xp = p.vertices.copy(); outp = np.empty_like(xp)
mp, pp, sp = dp.kernel_tables()
scene_p = (mp, pp, sp, cons, vb, g, 1.0)
tep = bench(lambda: stepper._velocity(xp, outp, scene_p, True), 500)
tb = bench(lambda: km.border_crossing(xp, dp.border_seg), 500)
print(f"free patch, 1600 cells, {dp.border_seg.shape[0]} border edges: border test {tb*1e6:.1f} us against one "
      f"checked evaluation {tep*1e6:.1f} us ({100*tb/tep:.1f}% of one evaluation, {100*tb/(6*tep):.1f}% of a "
      "dopri5 step)")
