"""Every writer is atomic: SIGKILLed at random moments while it overwrites a good file, it
leaves the old file or the new one, never neither (issue 17).

One subprocess per writer imports vmenv once, then forks a writer that overwrites the target
with versions A and B in turn, kills it with SIGKILL after a random delay, and checks the
target; it repeats that KILLS times and reports the outcomes.
"""

import json
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from vmenv import generate, io
from vmenv.data import atomic

KILLS = 10

SCRIPT = textwrap.dedent("""
    import json, os, random, signal, sys, time
    import numpy as np
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from vmenv import generate, io
    from vmenv.data import atomic

    kind, d, kills = sys.argv[1], sys.argv[2], int(sys.argv[3])
    A = generate.periodic_voronoi(30, seed=1, lloyd=1)
    B = generate.periodic_voronoi(30, seed=2, lloyd=1)
    target = os.path.join(d, {"npz": "t.npz", "nc": "t.nc", "vtp": "t.vtp", "png": "t.png", "json": "t.json"}[kind])
    figs = {}
    for name, t in (("A", A), ("B", B)):
        fig, ax = plt.subplots(figsize=(3, 3))
        ax.plot(t.vertices[:, 0], t.vertices[:, 1], ".")
        figs[name] = fig

    def write(name, path=target):
        t = A if name == "A" else B
        if kind == "npz":
            io.save_tissue(path, t)
        elif kind == "nc":
            with io.TrajectoryWriter(path, t) as w:
                for k in range(3):
                    w.append(float(k), t)
                w.finish()
        elif kind == "vtp":
            io.write_vtp(path, t)
        elif kind == "png":
            atomic.savefig(figs[name], path, dpi=60)
        else:
            atomic.write_json(path, {"name": name, "vertices": t.vertices})

    refs = {}
    for name in ("A", "B"):
        p = os.path.join(d, "ref_" + name + os.path.splitext(target)[1])
        write(name, p)
        refs[name] = open(p, "rb").read()

    def which():
        try:
            if kind == "npz":
                v = io.load_tissue(target).vertices
            elif kind == "nc":
                v = io.load_trajectory(target).frame(0).vertices
            else:
                data = open(target, "rb").read()
                return next((n for n, r in refs.items() if r == data), "neither")
        except Exception as exc:
            return "unreadable: " + type(exc).__name__
        return next((n for n, t in (("A", A), ("B", B)) if np.array_equal(v, t.vertices)), "neither")

    write("A")
    rng = random.Random(17)
    outcomes = []
    for i in range(kills):
        pid = os.fork()
        if pid == 0:
            k = 0
            while True:
                write("B" if k % 2 == 0 else "A")
                k += 1
        time.sleep(rng.uniform(0.0, 0.08))
        os.kill(pid, signal.SIGKILL)
        os.waitpid(pid, 0)
        outcomes.append(which())
    print(json.dumps(outcomes))
""")


@pytest.mark.parametrize("kind", ["npz", "nc", "vtp", "png", "json"])
def test_sigkilled_writer_leaves_the_old_file_or_the_new_one(kind, tmp_path):
    proc = subprocess.run([sys.executable, "-c", SCRIPT, kind, str(tmp_path), str(KILLS)], capture_output=True,
                          text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    outcomes = json.loads(proc.stdout.strip().splitlines()[-1])
    assert len(outcomes) == KILLS
    assert set(outcomes) <= {"A", "B"}, outcomes


def test_atomic_path_keeps_the_old_file_when_the_writer_raises(tmp_path):
    target = tmp_path / "x.txt"
    atomic.write_text(target, "old")
    with pytest.raises(RuntimeError):
        with atomic.atomic_path(target) as tmp:
            tmp.write_text("half")
            raise RuntimeError("killed")
    assert target.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["x.txt"]  # no temporary file left


def test_trajectory_writer_closed_before_its_first_frame_keeps_the_old_file(tmp_path):
    t = generate.periodic_voronoi(12, seed=1, lloyd=1)
    io.save_trajectory(tmp_path / "t.nc", __import__("vmenv").integrate(t, 1.0, save_every=0.5))
    with io.TrajectoryWriter(tmp_path / "t.nc", t):
        pass  # a run that failed before its first frame
    assert len(io.load_trajectory(tmp_path / "t.nc").times) == 3
    assert sorted(p.name for p in tmp_path.iterdir()) == ["t.nc"]


def test_save_tissue_adds_npz_and_returns_the_path(tmp_path):
    t = generate.hexagonal(4, 4)
    p = io.save_tissue(tmp_path / "plain", t)
    assert p.name == "plain.npz" and np.array_equal(io.load_tissue(p).vertices, t.vertices)
