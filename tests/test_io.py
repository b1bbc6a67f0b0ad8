"""vmenv.io: lossless tissues, netCDF trajectories (complete and interrupted), VTK export."""

import subprocess
import sys
import textwrap

import numpy as np
import pytest

import vmenv
from vmenv import generate, io
from vmenv.gauge import zpg_target_areas


def _hetero(t, seed=0):
    rng = np.random.default_rng(seed)
    n = t.n_cells
    a0 = rng.uniform(0.8, 1.2, n)
    return t.replace(K_A=rng.uniform(0.5, 3.0, n), A0=a0, K_L=rng.uniform(0.5, 1.5, n),
                     L0=rng.uniform(3.4, 3.8, n) * np.sqrt(a0), cell_types=rng.integers(0, 3, n))


@pytest.fixture(scope="module")
def periodic():
    return _hetero(generate.periodic_voronoi(30, seed=3, lloyd=2))


@pytest.fixture(scope="module")
def patch():
    return _hetero(generate.voronoi_patch(25, seed=4, lloyd=2), seed=1)


def _same_tissue(a, b):
    assert np.array_equal(a.vertices, b.vertices)
    assert np.array_equal(a.topology.ptr, b.topology.ptr) and np.array_equal(a.topology.idx, b.topology.idx)
    for k in ("K_A", "A0", "K_L", "L0"):
        assert np.array_equal(getattr(a, k), getattr(b, k)), k
    assert a.border == b.border and a.gamma == b.gamma
    assert np.array_equal(a.line_tension, b.line_tension)
    assert np.array_equal(vmenv.forces(a), vmenv.forces(b))
    assert vmenv.energy(a) == vmenv.energy(b)


def test_tissue_round_trip_periodic_is_bit_for_bit(periodic, tmp_path):
    t = periodic.replace(gamma=2.5)
    back = io.load_tissue(io.save_tissue(tmp_path / "t.npz", t))
    _same_tissue(t, back)
    assert np.array_equal(back.box, t.box) and np.array_equal(back.cell_types, t.cell_types)


@pytest.mark.parametrize("border", ["free", "fixed", "driven"])
def test_tissue_round_trip_finite_borders(patch, tmp_path, border):
    rng = np.random.default_rng(2)
    nb = patch.border_segments.shape[0]
    kw = {"border": border, "line_tension": rng.uniform(0, 0.3, nb)}
    if border == "driven":
        kw["border_velocity"] = rng.normal(size=(patch.border_vertices.size, 2))
    t = patch.replace(**kw)
    back = io.load_tissue(io.save_tissue(tmp_path / "t", t))  # ".npz" appended
    _same_tissue(t, back)
    assert back.box is None
    if border == "driven":
        assert np.array_equal(back.border_velocity, t.border_velocity)
        assert np.array_equal(vmenv.forces(back, time=1.0), vmenv.forces(t, time=1.0))


def test_callable_border_velocity_cannot_be_saved(patch, tmp_path):
    t = patch.replace(border="driven", border_velocity=lambda r, time: 0.1 * r)
    with pytest.raises(ValueError, match="callable"):
        io.save_tissue(tmp_path / "t.npz", t)
    with pytest.raises(ValueError, match="callable"):
        io.TrajectoryWriter(tmp_path / "t.nc", t)


def test_load_tissue_errors(tmp_path):
    with pytest.raises(FileNotFoundError):
        io.load_tissue(tmp_path / "missing.npz")
    np.savez(tmp_path / "other.npz", a=np.zeros(3))
    with pytest.raises(ValueError, match="not a vmenv tissue"):
        io.load_tissue(tmp_path / "other.npz")
    (tmp_path / "junk.nc").write_text("not netcdf")
    with pytest.raises(ValueError, match="not a readable netCDF"):
        io.load_tissue(tmp_path / "junk.nc")


def test_trajectory_round_trip_with_t1_and_zpg(periodic, tmp_path):
    traj = vmenv.integrate(periodic, 6.0, save_every=1.0, gauge="zpg")
    path = io.save_trajectory(tmp_path / "run.nc", traj, initial=periodic, units={"length": "um"})
    back = io.load_trajectory(path)
    assert np.array_equal(back.times, traj.times) and np.array_equal(back.vertices, traj.vertices)
    assert np.array_equal(back.A0, traj.A0) and np.array_equal(back.mean_pressure, traj.mean_pressure)
    assert back.gauge == "zpg" and back.n_steps == traj.n_steps and back.n_t1 == traj.n_t1
    assert traj.n_t1 > 0  # the run changes topology, which the file must follow
    for k in range(len(traj.times)):
        a, b = traj.frame(k), back.frame(k)
        assert np.array_equal(a.topology.idx, b.topology.idx) and np.array_equal(a.topology.ptr, b.topology.ptr)
        assert np.array_equal(vmenv.forces(a), vmenv.forces(b))
    with io.open_trajectory(path) as ds:
        assert ds.attrs["gauge"] == "zpg" and ds.attrs["units_length"] == "um" and ds.attrs["complete"] == 1
        assert ds["vertices"].dims == ("time", "vertex", "xy")
        assert np.array_equal(ds["K_A"].values, periodic.K_A)
        assert ds.attrs["gauge_pressure"] == pytest.approx(float(np.mean(periodic.K_A * periodic.A0)))


def test_writer_frames_match_the_run(periodic, tmp_path):
    """on_save writes each frame as it is computed: positions as the run, A0 in the ZPG."""
    with io.TrajectoryWriter(tmp_path / "w.nc", periodic, gauge="zpg") as w:
        traj = vmenv.integrate(periodic, 3.0, save_every=0.5, gauge="zpg", on_save=w)
        w.finish(traj)
    back = io.load_trajectory(tmp_path / "w.nc")
    assert np.array_equal(back.vertices, traj.vertices)
    for k in range(len(back.times)):
        t = back.frame(k)
        assert np.array_equal(t.A0, zpg_target_areas(periodic.K_A, periodic.A0, t.areas()))
        assert abs(np.mean(-t.K_A * (t.areas() - t.A0))) < 1e-12


def test_interrupted_run_keeps_every_completed_frame(tmp_path):
    """A process killed (SIGKILL, no clean-up) during a run leaves a readable file."""
    path = tmp_path / "killed.nc"
    script = textwrap.dedent(f"""
        import os, signal
        import vmenv
        from vmenv import generate, io
        t = generate.periodic_voronoi(20, seed=1, lloyd=2)
        w = io.TrajectoryWriter({str(path)!r}, t)
        def on_save(k, time, tissue):
            w(k, time, tissue)
            if k == 3:
                os.kill(os.getpid(), signal.SIGKILL)
        vmenv.integrate(t, 10.0, save_every=1.0, on_save=on_save)
    """)
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, timeout=120)
    assert proc.returncode != 0  # it was killed
    back = io.load_trajectory(path)
    assert len(back.times) == 4 and np.array_equal(back.times, [0.0, 1.0, 2.0, 3.0])
    assert back.n_steps == -1  # the counters of a run that never finished are unknown
    with io.open_trajectory(path) as ds:
        assert ds.attrs["complete"] == 0
    reference = vmenv.integrate(generate.periodic_voronoi(20, seed=1, lloyd=2), 3.0, save_every=1.0)
    assert np.array_equal(back.vertices, reference.vertices)


def test_vtp_polygons_have_the_cell_areas(periodic, patch, tmp_path):
    for t in (periodic, patch):
        pts, polys, data = io.read_vtp(io.write_vtp(tmp_path / "t.vtp", t))
        assert len(polys) == t.n_cells and np.all(pts[:, 2] == 0)
        shoelace = np.array([io.polygon_area(pts[p]) for p in polys])
        np.testing.assert_allclose(shoelace, t.areas(), rtol=1e-12)
        np.testing.assert_array_equal(data["K_A"], t.K_A)
        np.testing.assert_array_equal(data["cell_type"], t.cell_types)
    pts, polys, _ = io.read_vtp(tmp_path / "t.vtp")
    assert np.array_equal(pts[:, :2], patch.vertices)  # 17 digits: exact


def test_vtp_series_has_a_pvd_index(periodic, tmp_path):
    traj = vmenv.integrate(periodic, 1.0, save_every=0.5)
    pvd = io.write_vtp_series(tmp_path / "vtk", traj)
    text = pvd.read_text()
    assert text.count("<DataSet") == 3 and (tmp_path / "vtk" / "frame_00002.vtp").exists()


def test_an_affine_border_flow_round_trips_through_npz_and_netcdf(patch, tmp_path):
    flow = vmenv.AffineFlow([[0.05, 0.01], [0.0, -0.05]], v0=[0.002, 0.0])
    t = patch.replace(border="driven", border_velocity=flow)
    back = io.load_tissue(io.save_tissue(tmp_path / "t.npz", t))
    assert isinstance(back.border_velocity, vmenv.AffineFlow)
    assert np.array_equal(back.border_velocity.G, flow.G) and np.array_equal(back.border_velocity.v0, flow.v0)
    _same_tissue(t, back)
    traj = vmenv.integrate(t, 0.5, save_every=0.25)
    tr_back = io.load_trajectory(io.save_trajectory(tmp_path / "run.nc", traj, initial=t))
    b = tr_back.frame(-1).border_velocity
    assert isinstance(b, vmenv.AffineFlow) and np.array_equal(b.G, flow.G) and np.array_equal(b.v0, flow.v0)
