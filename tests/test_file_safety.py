"""Nothing a user owns is ever lost or exposed (issue 23, findings 1-6).

One test (or a few) per finding: --overwrite replaces only what vmenv wrote; a failing run
never replaces a good output; readers refuse files that point outside themselves, FIFOs and
oversize declarations; a reader never stops a live run, emcee backends refuse another
posterior, a second writer and foreign files; a full disk is one line, exit 2, no crash;
SIGTERM and SIGKILL leave nothing the next run does not clean.  The kill and disk-full
harnesses run many attempts in the slow suite and a few here.
"""

import dataclasses
import io as _io
import json
import os
import random
import resource
import signal
import subprocess
import sys
import time
import zipfile

import h5py
import numpy as np
import pytest

from vmenv import generate, io
from vmenv.cli import main as vmenv_main
from vmenv.errors import InputError

SCENE = """
[tissue]
generator = "periodic_voronoi"
n_cells = 20
seed = 2

[integrate]
t_end = 0.5
save_every = 0.25
"""
MANIFEST = ".vmenv-output.json"
FAILING = SCENE.replace("t_end = 0.5", 't_end = 50.0\nmethod = "euler"\ndt = 40.0')
LONG = SCENE.replace("t_end = 0.5\nsave_every = 0.25", "t_end = 2000.0\nsave_every = 0.5")


def cli(argv, capsys):
    rc = vmenv_main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return rc, err


def one_line(err):
    return len(err.strip().splitlines()) == 1 and "Traceback" not in err


def snapshot(folder):
    """{relative path: bytes} of every file under ``folder``."""
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.fixture
def scene(tmp_path):
    p = tmp_path / "scenes" / "s.toml"
    p.parent.mkdir()
    p.write_text(SCENE)
    return p


@pytest.fixture
def done(tmp_path, scene, capsys):
    """A folder written by `vmenv run`."""
    out = tmp_path / "out"
    assert cli(["run", scene, "--out", out, "--quiet"], capsys)[0] == 0
    return out


def dead_pid():
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


# -- 1. --overwrite replaces only what vmenv wrote ------------------------------------------
def test_overwrite_refuses_a_folder_of_the_users(tmp_path, scene, capsys):
    home = tmp_path / "decoy"
    (home / "Documents").mkdir(parents=True)
    (home / "notes.txt").write_text("mine")
    (home / ".bashrc").write_text("export X=1")
    (home / "Documents" / "thesis.tex").write_text("\\section{}")
    before = snapshot(home)
    rc, err = cli(["run", scene, "--out", home, "--overwrite", "--quiet"], capsys)
    assert rc == 2 and one_line(err) and "vmenv did not write it" in err and str(home) in err
    assert snapshot(home) == before


def test_overwrite_refuses_a_vmenv_folder_holding_a_file_of_the_users(done, scene, capsys):
    (done / "notes.txt").write_text("mine")
    before = snapshot(done)
    rc, err = cli(["run", scene, "--out", done, "--overwrite", "--quiet"], capsys)
    assert rc == 2 and one_line(err) and "notes.txt" in err and "did not write" in err
    assert snapshot(done) == before


def test_a_killed_run_can_be_replaced_but_a_users_file_beside_its_output_cannot(done, scene, capsys):
    """The command's file patterns stand in for the list of a run killed before writing it,
    never for a finished run's list: a user's frame_9.png beside a finished render stays."""
    m = json.loads((done / MANIFEST).read_text())
    (done / MANIFEST).write_text(json.dumps(dict(m, complete=False, listed=False, files=[])))
    assert cli(["run", scene, "--out", done, "--overwrite", "--quiet"], capsys)[0] == 0
    assert cli(["render", done / "trajectory.nc", "--out", done.parent / "r"], capsys)[0] == 0
    (done.parent / "r" / "frame_99999.png").write_bytes(b"mine")
    rc, err = cli(["render", done / "trajectory.nc", "--out", done.parent / "r", "--overwrite"], capsys)
    assert rc == 2 and "frame_99999.png" in err
    assert (done.parent / "r" / "frame_99999.png").read_bytes() == b"mine"


def test_overwrite_refuses_the_folder_of_an_input(done, scene, tmp_path, capsys):
    before = snapshot(done)
    # render a trajectory into its own folder
    rc, err = cli(["render", done / "trajectory.nc", "--out", done, "--overwrite"], capsys)
    assert rc == 2 and one_line(err) and "an input of this run" in err
    # a run whose scene (or tissue file) lives in the folder, or below it
    rc, err = cli(["run", done / "scene.toml", "--out", done, "--overwrite", "--quiet"], capsys)
    assert rc == 2 and one_line(err) and "an input of this run" in err
    assert snapshot(done) == before
    (tmp_path / "t.toml").write_text(SCENE.replace('generator = "periodic_voronoi"',
                                                   f'generator = "file"\nfile = "{done / "final.npz"}"'))
    rc, err = cli(["run", tmp_path / "t.toml", "--out", done, "--overwrite", "--quiet"], capsys)
    assert rc == 2 and one_line(err) and "an input of this run" in err
    assert snapshot(done) == before


@pytest.mark.parametrize("where", ["cwd", "parent", "home"])
def test_overwrite_refuses_the_current_folder_its_parents_and_home(done, scene, tmp_path, capsys, monkeypatch,
                                                                   where):
    before = snapshot(done)
    if where == "cwd":
        monkeypatch.chdir(done)
        out = "."
    elif where == "parent":
        (done / "sub").mkdir()
        monkeypatch.chdir(done / "sub")
        out = ".."
    else:
        monkeypatch.setenv("HOME", str(done))
        out = done
    rc, err = cli(["run", scene, "--out", out, "--overwrite", "--quiet"], capsys)
    assert rc == 2 and one_line(err) and "refusing to replace" in err
    if where != "parent":
        assert snapshot(done) == before


def test_overwrite_replaces_a_folder_vmenv_wrote_and_records_a_manifest(done, scene, capsys):
    m = json.loads((done / MANIFEST).read_text())
    assert m["complete"] and sorted(m["files"]) == ["final.npz", "scene.toml", "trajectory.nc"]
    old = (done / "trajectory.nc").read_bytes()
    assert cli(["run", scene, "--out", done, "--overwrite", "--quiet", "--t-end", "0.75"], capsys)[0] == 0
    assert (done / "trajectory.nc").read_bytes() != old
    assert sorted(p.name for p in done.parent.iterdir()) == ["out", "scenes"]  # no litter beside it


def test_the_two_rename_fallback_of_the_swap(done, scene, capsys, monkeypatch):
    """Where renameat2(RENAME_EXCHANGE) is not supported, the swap is two renames."""
    from vmenv.cli import outdir

    monkeypatch.setattr(outdir, "_exchange", lambda a, b: False)
    old = (done / "trajectory.nc").read_bytes()
    assert cli(["run", scene, "--out", done, "--overwrite", "--quiet", "--t-end", "0.75"], capsys)[0] == 0
    assert (done / "trajectory.nc").read_bytes() != old and (done / "final.npz").exists()
    assert sorted(p.name for p in done.parent.iterdir()) == ["out", "scenes"]


def test_recovery_after_a_kill_between_the_two_renames(done, tmp_path):
    """The two-step fallback of the swap killed between its renames: the target is missing,
    old and new are hidden; the next command on that target puts the completed output back."""
    pid = dead_pid()
    old = tmp_path / f".out.vmenv-{pid}-0123abcd.old"
    os.rename(done, old)
    before = snapshot(old)
    foreign = tmp_path / f".out.vmenv-{pid}-89abcdef.new"  # a look-alike without our manifest: not touched
    foreign.mkdir()
    (foreign / "x").write_text("y")
    from vmenv.cli.outdir import recover

    recover(done)
    assert snapshot(done) == before and not old.exists() and (foreign / "x").exists()


def test_litter_of_a_killed_swap_is_removed_by_the_next_run(done, scene, tmp_path, capsys):
    pid = dead_pid()
    litter = tmp_path / f".out.vmenv-{pid}-0123abcd.new"
    litter.mkdir()
    (litter / "trajectory.nc").write_bytes(b"half")
    (litter / MANIFEST).write_text(json.dumps({"format": "vmenv-output", "target": "out", "pid": pid,
                                               "complete": False, "listed": False, "files": [],
                                               "expected": ["trajectory.nc"]}))
    assert cli(["run", scene, "--out", done, "--overwrite", "--quiet"], capsys)[0] == 0
    assert not litter.exists()


def _start_long_run(tmp_path, out, *extra, text=LONG):
    (tmp_path / "long.toml").write_text(text)
    return subprocess.Popen([sys.executable, "-m", "vmenv", "run", str(tmp_path / "long.toml"), "--out", str(out),
                             "--quiet", *extra], stderr=subprocess.PIPE, text=True)


def _wait_for(predicate, timeout=120):
    t_end = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > t_end:
            raise TimeoutError
        time.sleep(0.05)


def test_sigterm_is_handled_like_ctrl_c(done, tmp_path):
    before = snapshot(done)
    p = _start_long_run(tmp_path, done, "--overwrite")
    _wait_for(lambda: any((d / "trajectory.nc").exists() for d in tmp_path.glob(".out.vmenv-*.new")))
    p.send_signal(signal.SIGTERM)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 128 + signal.SIGTERM and one_line(err) and "terminated" in err
    assert snapshot(done) == before
    assert not list(tmp_path.glob(".out*"))  # its temporary folder is gone


# -- 2. a failing run never replaces a good output ----------------------------------------
def test_a_failing_run_with_overwrite_keeps_the_good_output(done, tmp_path, capsys):
    before = snapshot(done)
    (tmp_path / "bad.toml").write_text(FAILING)
    rc, err = cli(["run", tmp_path / "bad.toml", "--out", done, "--overwrite", "--quiet"], capsys)
    assert rc == 2 and one_line(err) and "the run failed" in err and str(tmp_path / "out.failed") in err
    assert snapshot(done) == before
    with io.open_trajectory(tmp_path / "out.failed" / "trajectory.nc") as ds:
        assert ds.attrs["complete"] == 0
    # a second failure replaces the first failed output (vmenv's), never the good one
    rc, err = cli(["run", tmp_path / "bad.toml", "--out", done, "--overwrite", "--quiet"], capsys)
    assert rc == 2 and snapshot(done) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.toml", "out", "out.failed", "scenes"]


# -- 3. readers that cannot be turned against the user -------------------------------------
@pytest.fixture
def trajectory(tmp_path):
    t = generate.periodic_voronoi(12, seed=1, lloyd=1)
    p = tmp_path / "t.nc"
    with io.TrajectoryWriter(p, t) as w:
        w.append(0.0, t)
        w.append(1.0, t)
        w.finish()
    return p


def _token(tmp_path):
    p = tmp_path / "secret.txt"
    p.write_bytes(b"TOKEN-0123456789" * 8)
    return p


def _crafted(trajectory, tmp_path, kind):
    token = _token(tmp_path)
    with h5py.File(trajectory, "a") as f:
        if kind == "external":
            f.create_dataset("leak", shape=(16,), dtype="f8", external=[(str(token), 0, 128)])
        elif kind == "virtual":
            with h5py.File(tmp_path / "src.h5", "w") as g:
                g["x"] = np.arange(16.0)
            layout = h5py.VirtualLayout(shape=(16,), dtype="f8")
            layout[:] = h5py.VirtualSource(str(tmp_path / "src.h5"), "x", shape=(16,))
            f.create_virtual_dataset("leak", layout)
        elif kind == "external_link":
            f["leak"] = h5py.ExternalLink(str(tmp_path / "src.h5"), "/x")
        elif kind == "soft_link":
            f["leak"] = h5py.SoftLink("/time")
        elif kind == "oversize":
            f.create_dataset("leak", shape=(10**9,), maxshape=(None,), chunks=(1024,), dtype="f8")
    return trajectory


@pytest.mark.parametrize("kind", ["external", "virtual", "external_link", "soft_link", "oversize"])
def test_a_crafted_netcdf_is_refused_by_every_reader(trajectory, tmp_path, kind):
    path = _crafted(trajectory, tmp_path, kind)
    for reader in (io.open_trajectory, io.load_trajectory, io.load_tissue):
        with pytest.raises(InputError, match="leak") as info:
            reader(path)
        assert str(path) in str(info.value)


def test_a_crafted_trajectory_is_not_copied_into_a_new_run(trajectory, tmp_path, capsys):
    path = _crafted(trajectory, tmp_path, "external")
    (tmp_path / "f.toml").write_text(SCENE.replace('generator = "periodic_voronoi"',
                                                   f'generator = "file"\nfile = "{path}"'))
    rc, err = cli(["run", tmp_path / "f.toml", "--out", tmp_path / "o", "--quiet"], capsys)
    assert rc == 2 and one_line(err) and "external file" in err
    assert not (tmp_path / "o").exists()


def _reads_in_a_child(code, timeout=60):
    """Run ``code`` in a fresh interpreter (a reader that blocks is killed, not waited for)."""
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=timeout)


@pytest.mark.parametrize("reader", ["vmenv.io.load_tissue", "vmenv.io.open_trajectory",
                                    "calibration.data.load_dataset", "calibration.mcmc.load_run"])
def test_a_fifo_is_refused_without_blocking(tmp_path, reader):
    fifo = tmp_path / ("pipe.nc" if "traj" in reader or "run" in reader else "pipe.npz")
    os.mkfifo(fifo)
    link = tmp_path / ("link" + fifo.suffix)
    link.symlink_to(fifo)
    module, name = reader.rsplit(".", 1)
    for path in (fifo, link):
        proc = _reads_in_a_child(f"import importlib, sys\nm = importlib.import_module({module!r})\n"
                                 f"try:\n    getattr(m, {name!r})({str(path)!r})\n"
                                 "except Exception as exc:\n    print(type(exc).__name__, exc)\n", timeout=60)
        assert "InputError" in proc.stdout and "FIFO" in proc.stdout, proc.stdout + proc.stderr


def test_an_npz_declaring_more_than_it_holds_is_refused(tmp_path):
    t = generate.periodic_voronoi(12, seed=1, lloyd=1)
    good = io.save_tissue(tmp_path / "t.npz", t)
    bomb = tmp_path / "bomb.npz"
    with zipfile.ZipFile(good) as src, zipfile.ZipFile(bomb, "w", zipfile.ZIP_DEFLATED) as dst:
        for info in src.infolist():
            data = src.read(info)
            if info.filename == "vertices.npy":  # a header declaring 10^10 rows, the data of a few
                header = {"descr": "<f8", "fortran_order": False, "shape": (10**10, 2)}
                buf = _io.BytesIO()
                np.lib.format.write_array_header_1_0(buf, header)
                data = buf.getvalue() + b"\0" * 64
            dst.writestr(info.filename, data)
    with pytest.raises(InputError, match="vertices.npy"):
        io.load_tissue(bomb)


# -- 4. writers that share -----------------------------------------------------------------
READER = """
import sys, h5py
f = h5py.File(sys.argv[1], "r")  # a plain reader: takes HDF5's shared file lock
print(f["time"].shape[0], flush=True)
sys.stdin.readline()
"""


def test_a_reader_holding_the_file_does_not_stop_the_writer(tmp_path):
    t = generate.periodic_voronoi(12, seed=1, lloyd=1)
    path = tmp_path / "live.nc"
    with io.TrajectoryWriter(path, t) as w:
        w.append(0.0, t)
        reader = subprocess.Popen([sys.executable, "-c", READER, str(path)], stdin=subprocess.PIPE,
                                  stdout=subprocess.PIPE, text=True)
        try:
            assert reader.stdout.readline().strip() == "1"
            for k in range(1, 4):
                w.append(float(k), t)
            w.finish()
        finally:
            reader.communicate("\n", timeout=30)
    assert len(io.load_trajectory(path).times) == 4


def test_a_reader_sees_only_finished_frames(trajectory):
    with h5py.File(trajectory, "a") as f:  # a writer caught after resizing for frame 2, before writing it
        f.attrs["n_frames"] = 1
    with io.open_trajectory(trajectory) as ds:
        assert ds.sizes["time"] == 1


@pytest.fixture(scope="module")
def problem():
    from calibration import data
    from calibration.problem import build_problem

    ds = data.synthetic_dataset(n_cells=16, times=(0.25, 0.5), sigma=0.002, seed=2)
    return ds, build_problem(ds, 1e-4)


def _walkers(ds, n_walk=6):
    from calibration import mcmc

    return mcmc.initial_ball(ds.truth_identifiable(), 0.01, 1, n_walk, 0)


def test_a_backend_refuses_a_resume_against_another_posterior(problem, tmp_path):
    from calibration import mcmc
    from calibration.problem import build_problem

    ds, (like, pars, priors, posts) = problem
    path = tmp_path / "b.h5"
    mcmc.run_ensembles(posts["gauge_fixed"], _walkers(ds), 2, seed=1, backend=path, progress=False)
    _, _, _, other = build_problem(dataclasses.replace(ds, sigma=ds.sigma * 100), 1e-4)
    before = path.read_bytes()
    with pytest.raises(InputError, match="sigma"):
        mcmc.run_ensembles(other["gauge_fixed"], _walkers(ds), 4, seed=1, backend=path, progress=False)
    assert path.read_bytes() == before
    assert mcmc.run_ensembles(posts["gauge_fixed"], _walkers(ds), 3, seed=1, backend=path,
                              progress=False).n_steps == 3


def test_one_writer_per_backend(problem, tmp_path):
    from calibration import mcmc

    ds, (_, _, _, posts) = problem
    path = tmp_path / "b.h5"
    lock = mcmc.BackendLock(path).acquire()  # another writer, alive (this process)
    try:
        with pytest.raises(InputError, match="another run"):
            mcmc.run_ensembles(posts["gauge_fixed"], _walkers(ds), 2, seed=1, backend=path, progress=False)
        assert not path.exists()
    finally:
        lock.release()
    # a lock left by a dead writer is stale: taken over
    import socket

    (tmp_path / "b.h5.lock").write_text(f"{dead_pid()} {socket.gethostname()}\n")
    assert mcmc.run_ensembles(posts["gauge_fixed"], _walkers(ds), 2, seed=1, backend=path,
                              progress=False).n_steps == 2
    assert not (tmp_path / "b.h5.lock").exists()


@pytest.mark.parametrize("kind", ["trajectory", "hdf5", "text"])
def test_a_file_that_is_not_a_backend_is_refused_untouched(problem, tmp_path, trajectory, kind):
    from calibration import mcmc

    ds, (_, _, _, posts) = problem
    path = {"trajectory": trajectory, "hdf5": tmp_path / "x.h5", "text": tmp_path / "x.txt"}[kind]
    if kind == "hdf5":
        with h5py.File(path, "w") as f:
            f["data"] = np.arange(3)
    elif kind == "text":
        path.write_text("my notes")
    before = path.read_bytes()
    with pytest.raises(InputError, match="not a"):
        mcmc.run_ensembles(posts["gauge_fixed"], _walkers(ds), 2, seed=1, backend=path, progress=False)
    assert path.read_bytes() == before
    with pytest.raises(InputError):
        mcmc.load_run(path)


def test_a_backend_whose_writer_died_is_not_read_as_complete(problem, tmp_path):
    from calibration import mcmc

    ds, (_, _, _, posts) = problem
    post = posts["gauge_fixed"]
    calls = {"n": 0}

    class Dies(Exception):
        pass

    def dying(theta):
        calls["n"] += 1
        if calls["n"] > 6 + 6 * 3:
            raise Dies
        return post(theta)

    path = tmp_path / "b.h5"
    with pytest.raises(Dies):
        mcmc.run_ensembles(dying, _walkers(ds), 10, seed=1, backend=path, progress=False)
    part = mcmc.load_run(path)
    assert 0 < part.n_steps < 10 and not part.complete
    full = mcmc.run_ensembles(post, _walkers(ds), 10, seed=1, backend=path, progress=False)
    assert full.n_steps == 10 and mcmc.load_run(path).complete


# -- 5. disk full and I/O errors -----------------------------------------------------------
def _limited(max_bytes):
    def set_limit():
        resource.setrlimit(resource.RLIMIT_FSIZE, (max_bytes, resource.RLIM_INFINITY))
    return set_limit


def _run_limited(args, max_bytes, timeout=300):
    return subprocess.run([sys.executable, "-m", "vmenv", *map(str, args)], capture_output=True, text=True,
                          timeout=timeout, preexec_fn=_limited(max_bytes))


def test_a_full_disk_is_one_line_exit_2_and_the_old_output_intact(done, tmp_path):
    before = snapshot(done)
    (tmp_path / "big.toml").write_text(SCENE.replace("n_cells = 20", "n_cells = 60").replace(
        "t_end = 0.5\nsave_every = 0.25", "t_end = 20.0\nsave_every = 0.05"))
    proc = _run_limited(["run", tmp_path / "big.toml", "--out", done, "--overwrite", "--quiet"], 200_000)
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert one_line(proc.stderr) and "trajectory.nc" in proc.stderr and "too large" in proc.stderr.lower()
    assert snapshot(done) == before


def test_ensure_room_names_the_file(tmp_path):
    from vmenv.data import atomic

    with pytest.raises(OSError) as info:
        atomic.ensure_room(tmp_path / "x.nc", 2**62)
    assert info.value.filename == str(tmp_path / "x.nc") and info.value.errno == 28


# -- 6. the kill and disk-full harnesses ---------------------------------------------------
def _kill_attempt(tmp_path, out, before, rng, i):
    """One `vmenv run --overwrite` SIGKILLed at a random moment (from its start to after its
    end: a short run, so some kills land in the swap); then the recovery the next command on
    the same target makes: the target is the old output or the new one, whole, and no litter is left."""
    p = _start_long_run(tmp_path, out, "--overwrite", text=SCENE.replace("t_end = 0.5", "t_end = 1.5"))
    time.sleep(rng.uniform(0.0, 5.0))
    p.kill()
    p.communicate(timeout=60)
    from vmenv.cli.outdir import recover

    recover(out)
    ok = out.is_dir() and snapshot(out) == before
    if not ok and out.is_dir():  # the new output, committed: it is whole and vmenv's
        m = json.loads((out / MANIFEST).read_text())
        ok = m["complete"] and sorted(m["files"]) == ["final.npz", "scene.toml", "trajectory.nc"] \
            and len(io.load_trajectory(out / "trajectory.nc").times) == 7
    litter = [q.name for q in tmp_path.glob(".out*")]
    return ok and not litter


def _harness(tmp_path, scene, capsys, n):
    out = tmp_path / "out"
    assert cli(["run", scene, "--out", out, "--quiet"], capsys)[0] == 0
    before = snapshot(out)
    rng = random.Random(23)
    outcomes = [_kill_attempt(tmp_path, out, before, rng, i) for i in range(n)]
    print(f"SIGKILL harness: {len(outcomes)} attempts, {sum(outcomes)} clean")
    return outcomes


def test_sigkill_during_overwrite_loses_nothing(tmp_path, scene, capsys):
    assert all(_harness(tmp_path, scene, capsys, 2))


@pytest.mark.slow
def test_sigkill_harness_many(tmp_path, scene, capsys):
    assert all(_harness(tmp_path, scene, capsys, 30))


@pytest.mark.slow
@pytest.mark.parametrize("limit", [20_000, 60_000, 150_000, 400_000, 1_000_000])
def test_disk_full_harness(tmp_path, scene, capsys, limit):
    """Every writer of `vmenv run` and `vmenv render` under a file-size limit: exit 0 or 2, one
    line, never a crash, and an older output intact."""
    out = tmp_path / "out"
    assert cli(["run", scene, "--out", out, "--quiet"], capsys)[0] == 0
    before = snapshot(out)
    (tmp_path / "big.toml").write_text(SCENE.replace("n_cells = 20", "n_cells = 60").replace(
        "t_end = 0.5\nsave_every = 0.25", "t_end = 5.0\nsave_every = 0.05"))
    for args in (["run", tmp_path / "big.toml", "--out", out, "--overwrite", "--quiet"],
                 ["render", out / "trajectory.nc", "--out", tmp_path / "r", "--overwrite"]):
        proc = _run_limited(args, limit)
        print(f"disk-full harness: vmenv {args[0]} under ulimit -f {limit:,} bytes: exit {proc.returncode}")
        assert proc.returncode in (0, 2) and (proc.returncode == 0 or one_line(proc.stderr)), proc.stderr[-2000:]
        if args[0] == "run" and proc.returncode:
            assert snapshot(out) == before


BACKEND_WRITER = """
import sys
from calibration import data, mcmc
from calibration.problem import build_problem

ds = data.synthetic_dataset(n_cells=16, times=(0.25, 0.5), sigma=0.002, seed=2)
posts = build_problem(ds, 1e-4)[3]
init = mcmc.initial_ball(ds.truth_identifiable(), 0.01, 1, 6, 0)
print("ready", flush=True)
mcmc.run_ensembles(posts["gauge_fixed"], init, int(sys.argv[2]), seed=1, backend=sys.argv[1], progress=False)
"""


def _backend_kill_attempts(problem, tmp_path, n):
    """SIGKILL a backend's writer at a random moment: the file is never read as complete, its
    lock is stale, and a resume of the same posterior finishes the run."""
    from calibration import mcmc

    ds, (_, _, _, posts) = problem
    rng = random.Random(5)
    clean = 0
    for i in range(n):
        path = tmp_path / f"b{i}.h5"
        p = subprocess.Popen([sys.executable, "-c", BACKEND_WRITER, str(path), "400"], stdout=subprocess.PIPE,
                             text=True)
        assert p.stdout.readline().strip() == "ready"
        time.sleep(rng.uniform(0.0, 3.0))
        p.kill()
        p.communicate(timeout=60)
        try:
            read_complete = mcmc.load_run(path).complete
        except (InputError, FileNotFoundError):
            read_complete = False  # killed before the first step: nothing to read, said in one error
        run = mcmc.run_ensembles(posts["gauge_fixed"], _walkers(ds), 3, seed=1, backend=path, progress=False)
        clean += (not read_complete or p.returncode == 0) and run.n_steps >= 3 and not path.with_name(
            path.name + ".lock").exists()
    print(f"backend SIGKILL harness: {n} attempts, {clean} clean")
    return clean


def test_sigkill_of_a_backend_writer(problem, tmp_path):
    assert _backend_kill_attempts(problem, tmp_path, 1) == 1


@pytest.mark.slow
def test_sigkill_of_a_backend_writer_many(problem, tmp_path):
    assert _backend_kill_attempts(problem, tmp_path, 12) == 12
