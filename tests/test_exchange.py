"""gran export / gran import (docs/FORMATS.md section 4), checked with independent readers:
ASE for the LAMMPS dump and extended XYZ, meshio for VTU, numpy for the columns, and the
LAMMPS data file of bench/lammps (written by another program) for the import."""

from __future__ import annotations

import math
from pathlib import Path

import h5py
import numpy as np
import pytest
from helpers import data_file, load_h5

from openmm_gran.cli.gran import main
from openmm_gran.files.state_file import load_state, save_state

REPO = Path(__file__).resolve().parents[1]
LAMMPS_DATA = REPO / "bench" / "lammps" / "dense_4000.data"

import ase.io as ase_io  # noqa: E402  (dependencies of the package, not optional)
import meshio  # noqa: E402


def gran(capsys, *argv):
    rc = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return rc, out, err


@pytest.fixture(scope="module")
def moving(tmp_path_factory):
    """dense_500 with random velocities and angular velocities, some grains moved to other
    periodic images, and a stored tangential history for some contacts."""
    s = load_state(data_file("dense_500.h5"))
    rng = np.random.default_rng(3)
    s.velocity = rng.normal(0, 1e-3, (s.n, 3))
    s.angular_velocity = rng.normal(0, 1.0, (s.n, 3))
    shift = rng.integers(-1, 2, (s.n, 3))
    s.position = s.position + shift * s.lengths
    path = tmp_path_factory.mktemp("exchange") / "moving.h5"
    save_state(s, path)
    return path, s


def wrapped(x, L):
    y = x - np.floor(x / L) * L
    return np.where(y >= L, y - L, y)


def periodic_contacts(x, r, L):
    """Touching pairs of a periodic packing by brute force (minimum image; the cells here
    are more than 4 diameters wide): i, j, centre distance, overlap."""
    d = x[None, :, :] - x[:, None, :]
    d -= np.round(d / L) * L
    dist = np.linalg.norm(d, axis=2)
    h = r[:, None] + r[None, :] - dist
    i, j = np.nonzero(np.triu(h > 0, 1))
    return i, j, dist[i, j], h[i, j]


def hertz(h, R, E, nu):
    """Hertz force between two equal spheres of radius R: (4/3) E* sqrt(R*) h^3/2 with
    E* = E / (2 (1 - nu^2)), R* = R/2."""
    return 4.0 / 3.0 * E / (2 * (1 - nu**2)) * np.sqrt(R / 2) * h**1.5


# ------------------------------------------------------------------ LAMMPS dump
def test_lammps_dump_read_by_ase(tmp_path, capsys, moving):
    path, s = moving
    out = tmp_path / "grains.dump"
    rc, _, err = gran(capsys, "export", path, "--format", "lammps-dump", "--out", out)
    assert rc == 0, err
    L = s.lengths
    frames = ase_io.read(out, format="lammps-dump-text", index=":")
    assert len(frames) == 1
    a = frames[0]
    assert len(a) == s.n
    np.testing.assert_allclose(a.cell.lengths(), L, rtol=1e-15)
    np.testing.assert_allclose(a.positions, wrapped(s.position, L), rtol=0, atol=1e-18)
    # the other columns, read with numpy: id type x y z radius v omega mass ix iy iz
    text = out.read_text().splitlines()
    k = text.index(next(t for t in text if t.startswith("ITEM: ATOMS")))
    assert text[k].split()[2:] == [
        "id",
        "type",
        "x",
        "y",
        "z",
        "radius",
        "vx",
        "vy",
        "vz",
        "omegax",
        "omegay",
        "omegaz",
        "mass",
        "ix",
        "iy",
        "iz",
    ]
    t = np.loadtxt(text[k + 1 :])
    np.testing.assert_array_equal(t[:, 0], np.arange(1, s.n + 1))
    np.testing.assert_array_equal(t[:, 1], 1)
    np.testing.assert_array_equal(t[:, 5], s.radius)
    np.testing.assert_array_equal(t[:, 6:9], s.velocity)
    np.testing.assert_array_equal(t[:, 9:12], s.angular_velocity)
    np.testing.assert_allclose(t[:, 12], 2500 * 4 / 3 * math.pi * s.radius**3, rtol=1e-15)
    # image flags give back the stored (unwrapped) positions
    np.testing.assert_allclose(t[:, 2:5] + t[:, 13:16] * L, s.position, rtol=0, atol=1e-17)


def test_lammps_dump_contacts_are_the_touching_pairs(tmp_path, capsys, moving):
    path, s = moving
    out = tmp_path / "g.dump"
    assert gran(capsys, "export", path, "--format", "lammps-dump", "--out", out)[0] == 0
    local = out.with_name("g.contacts.dump").read_text().splitlines()
    k = next(n for n, t in enumerate(local) if t.startswith("ITEM: ENTRIES"))
    assert local[k].split()[2:] == [
        "id1",
        "id2",
        "fx",
        "fy",
        "fz",
        "fn",
        "ftx",
        "fty",
        "ftz",
        "ft",
        "overlap",
    ]
    nc = int(local[local.index("ITEM: NUMBER OF ENTRIES") + 1])
    t = np.loadtxt(local[k + 1 : k + 1 + nc], ndmin=2)
    i, j, dist, h = periodic_contacts(s.position, s.radius, s.lengths)
    assert nc == len(i) > 1000
    got = {(int(a) - 1, int(b) - 1): row for a, b, row in zip(t[:, 0], t[:, 1], t)}
    assert set(got) == set(zip(i.tolist(), j.tolist()))
    fn = np.array([got[(a, b)][5] for a, b in zip(i, j)])
    np.testing.assert_allclose(fn, hertz(h, 5e-4, 70e9, 0.3), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose([got[(a, b)][10] for a, b in zip(i, j)], h, rtol=1e-9, atol=1e-17)
    # no tangential history in this state: the force is normal, along the branch vector
    np.testing.assert_array_equal(t[:, 6:10], 0.0)
    np.testing.assert_allclose(np.linalg.norm(t[:, 2:5], axis=1), t[:, 5], rtol=1e-12)


# ------------------------------------------------------------------ extended XYZ
def test_extxyz_read_by_ase(tmp_path, capsys, moving):
    path, s = moving
    out = tmp_path / "grains.xyz"
    rc, _, err = gran(capsys, "export", path, "--format", "extxyz", "--out", out)
    assert rc == 0, err
    assert "no bonds" in err  # says that contacts are not in this format
    a = ase_io.read(out, index=":")
    assert len(a) == 1
    a = a[0]
    np.testing.assert_array_equal(a.positions, s.position)
    np.testing.assert_allclose(a.cell.array, s.cell, rtol=1e-15)
    assert a.pbc.all()
    np.testing.assert_array_equal(a.arrays["radius"], s.radius)
    np.testing.assert_array_equal(a.arrays["velocities"], s.velocity)
    np.testing.assert_array_equal(a.arrays["angular_velocity"], s.angular_velocity)
    np.testing.assert_array_equal(a.arrays["material"], 0)
    assert set(a.get_chemical_symbols()) == {"H"}


# ------------------------------------------------------------------ VTU
def test_vtu_read_by_meshio(tmp_path, capsys, moving):
    path, s = moving
    out = tmp_path / "grains.vtu"
    rc, _, err = gran(capsys, "export", path, "--format", "vtu", "--out", out)
    assert rc == 0, err
    m = meshio.read(out)
    np.testing.assert_array_equal(m.points, s.position)
    np.testing.assert_array_equal(m.point_data["radius"], s.radius)
    np.testing.assert_array_equal(m.point_data["velocity"], s.velocity)
    np.testing.assert_array_equal(m.point_data["angular_velocity"], s.angular_velocity)
    c = meshio.read(tmp_path / "grains.contacts.vtu")
    lines = c.cells_dict["line"]
    i, j, dist, h = periodic_contacts(s.position, s.radius, s.lengths)
    assert len(lines) == len(i)
    seg = c.points[lines[:, 1]] - c.points[lines[:, 0]]
    id1 = c.cell_data["id1"][0] - 1
    id2 = c.cell_data["id2"][0] - 1
    key = {(a, b): k for k, (a, b) in enumerate(zip(i.tolist(), j.tolist()))}
    order = np.array([key[(a, b)] for a, b in zip(id1.tolist(), id2.tolist())])
    # segments start at grain i and have the centre distance (periodic image of j)
    np.testing.assert_allclose(c.points[lines[:, 0]], s.position[id1], rtol=0, atol=0)
    np.testing.assert_allclose(np.linalg.norm(seg, axis=1), dist[order], rtol=1e-12)
    np.testing.assert_allclose(
        c.cell_data["normal_force"][0], hertz(h[order], 5e-4, 70e9, 0.3), rtol=1e-9, atol=1e-12
    )


# ------------------------------------------------------------------ trajectories
@pytest.fixture(scope="module")
def trajectory(tmp_path_factory):
    d = tmp_path_factory.mktemp("traj")
    out = d / "run.h5"
    assert (
        main(
            [
                "run",
                str(data_file("dense_500.h5")),
                "--out",
                str(out),
                "--steps",
                "20",
                "--every",
                "10",
            ]
        )
        == 0
    )
    return out


def test_trajectory_exports_every_frame(tmp_path, capsys, trajectory):
    with h5py.File(trajectory, "r") as f:
        x = f["trajectory/position"][()]
        v = f["trajectory/velocity"][()]
        t = f["trajectory/time"][()]
        off = f["trajectory/contacts/offsets"][()]
        fn = f["trajectory/contacts/normal_force"][()]
        L = np.diag(f["cell/matrix"][()])
    assert len(x) == 3 and np.abs(v[-1]).max() > 0
    dump = tmp_path / "run.dump"
    assert gran(capsys, "export", trajectory, "--format", "lammps-dump", "--out", dump)[0] == 0
    frames = ase_io.read(dump, format="lammps-dump-text", index=":")
    assert len(frames) == 3
    for k, a in enumerate(frames):
        np.testing.assert_allclose(a.positions, wrapped(x[k], L), rtol=0, atol=1e-18)
    xyz = tmp_path / "run.xyz"
    assert gran(capsys, "export", trajectory, "--format", "extxyz", "--out", xyz)[0] == 0
    frames = ase_io.read(xyz, index=":")
    assert [a.info["Time"] for a in frames] == list(t)
    for k, a in enumerate(frames):
        np.testing.assert_array_equal(a.positions, x[k])
        np.testing.assert_array_equal(a.arrays["velocities"], v[k])
    vtu = tmp_path / "run.vtu"
    rc, _, err = gran(capsys, "export", trajectory, "--format", "vtu", "--out", vtu)
    assert rc == 0, err
    pvd = (tmp_path / "run.pvd").read_text()
    files = [
        line.split('file="')[1].split('"')[0] for line in pvd.splitlines() if "<DataSet" in line
    ]
    assert len(files) == 6
    for k in range(3):
        m = meshio.read(tmp_path / files[2 * k])
        np.testing.assert_array_equal(m.points, x[k])
        c = meshio.read(tmp_path / files[2 * k + 1])
        np.testing.assert_array_equal(
            np.sort(c.cell_data["normal_force"][0]), np.sort(fn[off[k] : off[k + 1]])
        )
    # a single frame; and a data file needs one
    one = tmp_path / "last.dump"
    assert (
        gran(
            capsys, "export", trajectory, "--format", "lammps-dump", "--frame", "-1", "--out", one
        )[0]
        == 0
    )
    a = ase_io.read(one, format="lammps-dump-text", index=":")
    assert len(a) == 1
    np.testing.assert_allclose(a[0].positions, wrapped(x[-1], L), rtol=0, atol=1e-18)
    rc, _, err = gran(
        capsys, "export", trajectory, "--format", "lammps-data", "--out", tmp_path / "all.data"
    )
    assert rc == 2 and "--frame" in err


# ------------------------------------------------------------------ import
def test_import_lammps_data_reproduces_the_packing(tmp_path, capsys):
    """bench/lammps/dense_4000.data (written for the LAMMPS benchmark) is the state
    data/dense_4000.h5: importing it gives back the same grains, cell and density."""
    out = tmp_path / "imported.h5"
    rc, _, err = gran(
        capsys,
        "import",
        LAMMPS_DATA,
        "--format",
        "lammps-data",
        "--out",
        out,
        "--damping-ratio",
        "0.5",
    )
    assert rc == 0, err
    ref = load_h5(data_file("dense_4000.h5"))  # independent reader
    got = load_state(out)
    assert got.n == ref.n == 4000
    np.testing.assert_array_equal(got.cell, ref.cell)
    np.testing.assert_array_equal(got.radius, ref.radius)
    np.testing.assert_array_equal(
        wrapped(got.position, got.lengths), wrapped(ref.position, ref.lengths)
    )
    np.testing.assert_array_equal(got.materials.density, [2500.0])
    np.testing.assert_array_equal(got.materials.young_modulus, [70e9])
    assert got.contact_model.friction == 0.3 and got.contact_model.damping_ratio == 0.5
    # same packing, so same contacts: the numbers of gran info agree
    rc, a, _ = gran(capsys, "info", out, "--json")
    rc, b, _ = gran(capsys, "info", data_file("dense_4000.h5"), "--json")
    import json

    a, b = json.loads(a), json.loads(b)
    for key in ("n_contacts", "solid_fraction", "pressure", "backbone_coordination"):
        assert a[key] == b[key], key


def test_export_lammps_data_matches_the_lammps_file(tmp_path, capsys):
    out = tmp_path / "d.data"
    assert (
        gran(capsys, "export", data_file("dense_4000.h5"), "--format", "lammps-data", "--out", out)[
            0
        ]
        == 0
    )

    def atoms(path):
        lines = Path(path).read_text().splitlines()
        k = next(n for n, t in enumerate(lines) if t.startswith("Atoms"))
        return np.array([[float(v) for v in t.split()[:7]] for t in lines[k + 2 : k + 2 + 4000]])

    np.testing.assert_array_equal(atoms(out), atoms(LAMMPS_DATA))


def test_dump_round_trip(tmp_path, capsys, moving):
    path, s = moving
    dump = tmp_path / "rt.dump"
    assert gran(capsys, "export", path, "--format", "lammps-dump", "--out", dump)[0] == 0
    out = tmp_path / "rt.h5"
    rc, _, err = gran(capsys, "import", dump, "--format", "lammps-dump", "--out", out)
    assert rc == 0, err
    got = load_state(out)
    np.testing.assert_allclose(got.position, s.position, rtol=0, atol=1e-17)
    np.testing.assert_array_equal(got.velocity, s.velocity)
    np.testing.assert_array_equal(got.angular_velocity, s.angular_velocity)
    np.testing.assert_array_equal(got.radius, s.radius)
    np.testing.assert_array_equal(got.materials.density, [2500.0])  # from the mass column


def test_import_data_file_with_velocities_images_and_two_types(tmp_path):
    from openmm_gran.files.exchange import import_lammps

    text = """polydisperse test (hand written)

3 atoms
2 atom types

-0.005 0.005 xlo xhi
0 0.01 ylo yhi
0 0.01 zlo zhi

Atoms # sphere

2 2 0.002 1000 0.001 0.005 0.005 1 0 0
1 1 0.001 2500 -0.004 0.005 0.005 0 0 0
3 1 0.001 2500 0.004 0.001 0.002 0 0 -1

Velocities

1 0.1 0.2 0.3 1 2 3
3 0 0 0 0 0 0
2 -0.1 0 0 0 0 -1
"""
    p = tmp_path / "three.data"
    p.write_text(text)
    s = import_lammps(p, "lammps-data")
    np.testing.assert_array_equal(s.radius, [5e-4, 1e-3, 5e-4])
    # shifted so that the box starts at 0; image flags unwrap
    np.testing.assert_allclose(
        s.position,
        [[0.001, 0.005, 0.005], [0.016, 0.005, 0.005], [0.009, 0.001, -0.008]],
        atol=1e-18,
    )
    np.testing.assert_array_equal(s.velocity[0], [0.1, 0.2, 0.3])
    np.testing.assert_array_equal(s.angular_velocity[1], [0, 0, -1])
    np.testing.assert_array_equal(s.materials.density[s.material], [2500, 1000, 2500])


@pytest.mark.parametrize(
    "text, message",
    [
        (
            "t\n\n1 atoms\n1 atom types\n0 1 xlo xhi\n0 1 ylo yhi\n0 1 zlo zhi\n0.1 0 0 xy xz yz\n"
            "\nAtoms # sphere\n\n1 1 0.1 1 0.5 0.5 0.5\n",
            "triclinic",
        ),
        (
            "t\n\n1 atoms\n1 atom types\n0 1 xlo xhi\n0 1 ylo yhi\n0 1 zlo zhi\n\n"
            "Atoms # atomic\n\n"
            "1 1 0.5 0.5 0.5\n",
            "atom_style sphere",
        ),
        (
            "t\n\n2 atoms\n1 atom types\n0 1 xlo xhi\n0 1 ylo yhi\n0 1 zlo zhi\n\n"
            "Atoms # sphere\n\n"
            "1 1 0.1 1 0.5 0.5 0.5\n",
            "header says 2 atoms",
        ),
        (
            "t\n\n1 atoms\n1 atom types\n0 1 xlo xhi\n0 1 ylo yhi\n0 1 zlo zhi\n\n"
            "Atoms # sphere\n\n"
            "1 1 0 1 0.5 0.5 0.5\n",
            "diameter 0",
        ),
    ],
)
def test_import_errors_name_the_problem(tmp_path, capsys, text, message):
    p = tmp_path / "bad.data"
    p.write_text(text)
    rc, _, err = gran(capsys, "import", p, "--format", "lammps-data", "--out", tmp_path / "x.h5")
    assert rc == 2 and message in err and "bad.data" in err
    assert not (tmp_path / "x.h5").exists()


def test_export_never_replaces(tmp_path, capsys):
    out = tmp_path / "g.vtu"
    out.write_text("keep")
    rc, _, err = gran(capsys, "export", data_file("dense_500.h5"), "--format", "vtu", "--out", out)
    assert rc == 2 and "exists" in err and out.read_text() == "keep"
    assert not (tmp_path / "g.contacts.vtu").exists()


# ------------------------------------------------------------------ 2D states
@pytest.fixture(scope="module")
def disks(tmp_path_factory):
    """A small periodic 2D packing written by hand: disks on a perturbed square lattice
    pressed together (overlaps 1 % of the radius along x), random velocities and spins."""
    from openmm_gran.state.state import ContactModel, Materials, State

    rng = np.random.default_rng(5)
    nx, r = 6, 1e-3
    a = 2 * r * 0.99  # lattice spacing: overlap 0.02 r along x and y
    g = np.array([(i, j) for i in range(nx) for j in range(nx)], float)
    x = (g + 0.5) * a
    x[::7] += np.array([-1.0, 2.0]) * nx * a  # some disks stored in other periodic images
    s = State(
        radius=np.full(nx * nx, r),
        position=x,
        cell=np.diag([nx * a, nx * a]),
        materials=Materials.disks(7.8),
        contact_model=ContactModel.linear(1e5, 0.3, damping_ratio=0.5),
        velocity=rng.normal(0, 1e-3, (nx * nx, 2)),
        angular_velocity=rng.normal(0, 1.0, nx * nx),
        dimension=2,
    )
    path = tmp_path_factory.mktemp("disks") / "disks.h5"
    save_state(s, path)
    return path, s


def test_2d_state_exports_in_the_plane_z_0(tmp_path, capsys, disks):
    """lammps-dump (ASE), contacts (brute force, linear law K_N h), extxyz (ASE), vtu
    (meshio) and lammps-data of a 2D state: z = 0, in-plane velocities, spins along z,
    a box straddling z = 0, masses rho_a pi R^2."""
    path, s = disks
    L = s.lengths
    dump = tmp_path / "d.dump"
    rc, _, err = gran(capsys, "export", path, "--format", "lammps-dump", "--out", dump)
    assert rc == 0, err
    a = ase_io.read(dump, format="lammps-dump-text", index=-1)
    np.testing.assert_allclose(a.cell.lengths()[:2], L, rtol=1e-15)
    np.testing.assert_allclose(a.cell.lengths()[2], 2 * s.radius.max(), rtol=1e-15)
    text = dump.read_text().splitlines()
    k = text.index(next(t for t in text if t.startswith("ITEM: ATOMS")))
    lo, hi = map(float, text[k - 1].split())
    assert lo < 0 < hi  # LAMMPS 2D: zlo < 0 < zhi
    t = np.loadtxt(text[k + 1 :])
    np.testing.assert_array_equal(t[:, 4], 0.0)  # z
    np.testing.assert_allclose(t[:, 2:4] + t[:, 13:15] * L, s.position, rtol=0, atol=1e-17)
    np.testing.assert_array_equal(t[:, 6:8], s.velocity)
    np.testing.assert_array_equal(t[:, 8], 0.0)
    np.testing.assert_array_equal(t[:, 9:11], 0.0)  # omega x, y
    np.testing.assert_array_equal(t[:, 11], s.angular_velocity)
    np.testing.assert_allclose(t[:, 12], 7.8 * math.pi * s.radius**2, rtol=1e-15)
    np.testing.assert_array_equal(t[:, 15], 0)  # iz
    # contacts: the brute-force touching pairs, F_N = K_N h, forces in the plane
    local = dump.with_name("d.contacts.dump").read_text().splitlines()
    kk = next(n for n, line in enumerate(local) if line.startswith("ITEM: ENTRIES"))
    c = np.loadtxt(local[kk + 1 :], ndmin=2)
    i, j, dist, h = periodic_contacts(s.position, s.radius, L)
    assert len(c) == len(i) == 2 * s.n  # square lattice: 4 neighbours
    got = {(int(p) - 1, int(q) - 1): row for p, q, row in zip(c[:, 0], c[:, 1], c)}
    assert set(got) == set(zip(i.tolist(), j.tolist()))
    np.testing.assert_allclose([got[(p, q)][5] for p, q in zip(i, j)], 1e5 * h, rtol=1e-9)
    np.testing.assert_array_equal(c[:, 4], 0.0)  # fz
    # extended XYZ: ASE reads the in-plane periodicity
    xyz = tmp_path / "d.xyz"
    assert gran(capsys, "export", path, "--format", "extxyz", "--out", xyz)[0] == 0
    b = ase_io.read(xyz, index=-1)
    assert list(b.pbc) == [True, True, False]
    np.testing.assert_allclose(b.positions[:, :2], s.position, rtol=0, atol=1e-18)
    np.testing.assert_array_equal(b.positions[:, 2], 0.0)
    # VTU: points at z = 0, spins along z
    vtu = tmp_path / "d.vtu"
    assert gran(capsys, "export", path, "--format", "vtu", "--out", vtu)[0] == 0
    m = meshio.read(vtu)
    np.testing.assert_array_equal(m.points[:, 2], 0.0)
    np.testing.assert_array_equal(m.point_data["angular_velocity"][:, 2], s.angular_velocity)
    # LAMMPS data file: areal density, z bounds straddling 0
    data = tmp_path / "d.data"
    assert gran(capsys, "export", path, "--format", "lammps-data", "--out", data)[0] == 0
    lines = data.read_text().splitlines()
    zlo, zhi = map(float, next(t for t in lines if t.endswith("zlo zhi")).split()[:2])
    assert zlo < 0 < zhi
    k = lines.index("Atoms # sphere")
    rows = np.loadtxt(lines[k + 2 : k + 2 + s.n])
    np.testing.assert_array_equal(rows[:, 3], 7.8)
    np.testing.assert_array_equal(rows[:, 6], 0.0)


def test_2d_lammps_files_import_back_as_disks(tmp_path, capsys, disks):
    """gran import --dimension 2 of the LAMMPS data file and dump that gran export writes for
    disks: the same disks (positions modulo the cell, radii, areal density, velocities,
    spins about z), a 2D state with the linear law of K_N = --normal-stiffness, and the same
    touching pairs (brute force). Without --dimension 2 the thin-box error says to give it;
    without --normal-stiffness, and for a file whose atoms are not at one z, a clear error."""
    from openmm_gran.files.state_file import load_state as load

    path, s = disks
    L = s.lengths
    wrap = lambda x: x - np.floor(x / L) * L  # noqa: E731
    for fmt, ext in (("lammps-data", "data"), ("lammps-dump", "dump")):
        f = tmp_path / f"d.{ext}"
        assert gran(capsys, "export", path, "--format", fmt, "--out", f, "--no-contacts")[0] == 0
        out = tmp_path / f"back_{ext}.h5"
        rc, _, err = gran(
            capsys,
            "import",
            f,
            "--format",
            fmt,
            "--out",
            out,
            "--dimension",
            "2",
            "--normal-stiffness",
            "1e5",
            "--damping-ratio",
            "0.5",
        )
        assert rc == 0, err
        b = load(out)
        assert b.dimension == 2 and b.position.shape == (s.n, 2)
        cm = b.contact_model
        assert (cm.normal, cm.tangential, cm.normal_stiffness, cm.friction) == (
            "linear",
            "linear",
            1e5,
            0.3,
        )
        np.testing.assert_allclose(b.lengths, L, rtol=1e-15)
        np.testing.assert_allclose(wrap(b.position), wrap(s.position), rtol=0, atol=1e-17)
        np.testing.assert_array_equal(b.radius, s.radius)
        np.testing.assert_allclose(b.materials.density[b.material], 7.8, rtol=1e-12)
        np.testing.assert_allclose(b.velocity, s.velocity, rtol=1e-15)
        np.testing.assert_allclose(b.angular_velocity, s.angular_velocity, rtol=1e-15)
        i, j, _, _ = periodic_contacts(b.position, b.radius, b.lengths)
        i0, j0, _, _ = periodic_contacts(s.position, s.radius, L)
        assert set(zip(i.tolist(), j.tolist())) == set(zip(i0.tolist(), j0.tolist()))
    data = tmp_path / "d.data"
    rc, _, err = gran(capsys, "import", data, "--format", "lammps-data", "--out", tmp_path / "x.h5")
    assert rc == 2 and "--dimension 2" in err
    rc, _, err = gran(
        capsys,
        "import",
        data,
        "--format",
        "lammps-data",
        "--out",
        tmp_path / "x.h5",
        "--dimension",
        "2",
    )
    assert rc == 2 and "--normal-stiffness" in err
    lines = data.read_text().splitlines()
    k = lines.index("Atoms # sphere") + 2
    w = lines[k].split()
    w[6] = "1e-4"  # one atom off the plane
    lines[k] = " ".join(w)
    bad = tmp_path / "bad.data"
    bad.write_text("\n".join(lines) + "\n")
    rc, _, err = gran(
        capsys,
        "import",
        bad,
        "--format",
        "lammps-data",
        "--out",
        tmp_path / "x.h5",
        "--dimension",
        "2",
        "--normal-stiffness",
        "1e5",
    )
    assert rc == 2 and "not a 2D file" in err and not (tmp_path / "x.h5").exists()
