"""State files (openmm_gran.files.state_file), trajectories and rerun recordings."""

from __future__ import annotations

import os
from pathlib import Path

import h5py
import numpy as np
import pytest
from helpers import shared_data

from openmm_gran.files.state_file import atomic_h5, load_state, save_state
from openmm_gran.state.state import ContactModel, Contacts, Materials, State, StateError

DENSE_500 = Path(shared_data("dense_500.h5"))


def tiny_state(n_extra: bool = True) -> State:
    """4 grains of radius 1 mm (one slightly larger) in a 4.5 mm cell, 2 contacts."""
    rng = np.random.default_rng(1)
    x = np.array([[1.0, 1.0, 1.0], [2.999, 1.0, 1.0], [1.0, 2.999, 1.0], [3.0, 3.0, 3.2]]) * 1e-3
    r = np.array([1e-3, 1e-3, 1e-3, 1.1e-3])
    s = State(
        radius=r,
        position=x,
        cell=np.diag([4.5e-3, 4.6e-3, 4.7e-3]),
        materials=Materials(
            np.array([70e9, 50e9]), np.array([0.3, 0.25]), np.array([2500.0, 2600.0])
        ),
        velocity=rng.normal(size=(4, 3)) * 1e-3,
        angular_velocity=rng.normal(size=(4, 3)),
        material=np.array([0, 1, 0, 1]),
        fixed=np.array([False, True, False, False]),
        contact_model=ContactModel(friction=0.45, damping_ratio=0.2, tangential="mindlin"),
        contacts=Contacts(
            np.array([[0, 1], [0, 2]]),
            np.array([[0, 0, 0], [0, 0, 0]]),
            rng.normal(size=(2, 3)) * 1e-3,
        ),
        time=1.234567890123e-5,
        step=178,
    )
    if n_extra:
        s.extras["cell/stress"] = rng.normal(size=(3, 3)) * 1e5
        s.extras["contacts/normal_force"] = np.array([0.1, 0.2])
        s.extras["contacts/overlap"] = np.array([1e-6, 1e-6])
        s.extras["dimensionless"] = {"kappa": 8400.5, "inertial_number": 1e-4}
        s.extras["source"] = "unit test"
    return s


def assert_same(a: State, b: State) -> None:
    for name in ("radius", "position", "cell", "velocity", "angular_velocity", "material", "fixed"):
        x, y = getattr(a, name), getattr(b, name)
        assert x.dtype == y.dtype and np.array_equal(x, y), name
    for name in ("young_modulus", "poisson_ratio", "density"):
        assert np.array_equal(getattr(a.materials, name), getattr(b.materials, name))
    assert a.contact_model == b.contact_model
    assert np.array_equal(a.contacts.pairs, b.contacts.pairs)
    assert np.array_equal(a.contacts.image, b.contacts.image)
    assert np.array_equal(a.contacts.tangential_force, b.contacts.tangential_force)
    assert a.time == b.time and a.step == b.step


def write_minimal(path, replace=None, drop=()):
    """A file with only the required items; ``replace`` {field: array} overrides or adds
    datasets, ``drop`` leaves fields out."""
    items = {
        "grains/radius": np.full(2, 1e-3),
        "grains/position": np.array([[1e-3, 1e-3, 1e-3], [3e-3, 3e-3, 3e-3]]),
        "materials/young_modulus": np.array([70e9]),
        "materials/poisson_ratio": np.array([0.3]),
        "materials/density": np.array([2500.0]),
        "cell/matrix": np.diag([5e-3, 5e-3, 5e-3]),
    }
    items.update(replace or {})
    with h5py.File(path, "w") as f:
        f.attrs["format"] = "openmm-gran/state"
        f.attrs["version"] = 1
        for k, v in items.items():
            if k not in drop:
                f.create_dataset(k, data=v)


# ------------------------------------------------------------------ round trip
def test_round_trip_exact(tmp_path):
    s = tiny_state()
    p = tmp_path / "s.h5"
    save_state(s, p)
    t = load_state(p)
    assert_same(s, t)
    assert np.array_equal(t.extras["cell/stress"], s.extras["cell/stress"])
    assert np.array_equal(t.extras["contacts/normal_force"], [0.1, 0.2])
    assert t.extras["dimensionless"] == {"kappa": 8400.5, "inertial_number": 1e-4}
    assert t.extras["source"] == "unit test"
    # and again: a second round trip is the identity too
    save_state(t, tmp_path / "t.h5")
    assert_same(t, load_state(tmp_path / "t.h5"))
    assert set(os.listdir(tmp_path)) == {"s.h5", "t.h5"}  # no temporary files left


def test_defaults_of_optional_items(tmp_path):
    p = tmp_path / "m.h5"
    write_minimal(p)
    s = load_state(p)
    assert s.n == 2 and s.time == 0.0 and s.step == 0
    assert np.array_equal(s.velocity, np.zeros((2, 3)))
    assert np.array_equal(s.angular_velocity, np.zeros((2, 3)))
    assert np.array_equal(s.material, [0, 0]) and not s.fixed.any()
    assert s.contact_model == ContactModel(0.3, 0.0, "mindlin")
    assert len(s.contacts) == 0 and s.extras == {}


def test_contacts_without_image_or_force(tmp_path):
    p = tmp_path / "c.h5"
    write_minimal(
        p,
        {
            "contacts/pairs": np.array([[0, 1]]),
            "grains/position": np.array([[0.5e-3, 1e-3, 1e-3], [3.45e-3, 1e-3, 1e-3]]),
        },
    )
    s = load_state(p)
    assert np.array_equal(s.contacts.image, [[-1, 0, 0]])  # j seen through the boundary
    assert np.array_equal(s.contacts.tangential_force, np.zeros((1, 3)))


@pytest.mark.parametrize(
    "field",
    [
        "grains/radius",
        "grains/position",
        "materials/young_modulus",
        "materials/poisson_ratio",
        "materials/density",
        "cell/matrix",
    ],
)
def test_missing_required_field(tmp_path, field):
    p = tmp_path / "bad.h5"
    write_minimal(p, drop={field})
    with pytest.raises(StateError) as e:
        load_state(p)
    assert str(p) in str(e.value) and field in str(e.value)


@pytest.mark.parametrize(
    "field,value",
    [
        ("grains/position", np.zeros((2, 2))),
        ("grains/velocity", np.zeros((3, 3))),
        ("materials/density", np.array([2500.0, 1.0])),
        ("cell/matrix", np.eye(2)),
        ("grains/material", np.array([0.5, 0.0])),
    ],
)
def test_wrong_shapes_and_types(tmp_path, field, value):
    p = tmp_path / "bad.h5"
    write_minimal(p, {field: value})
    with pytest.raises(StateError) as e:
        load_state(p)
    assert str(p) in str(e.value) and field in str(e.value)


def test_format_and_version_checked(tmp_path):
    p = tmp_path / "v.h5"
    write_minimal(p)
    with h5py.File(p, "a") as f:
        f.attrs["version"] = 2
    with pytest.raises(StateError, match="version 2"):
        load_state(p)
    with h5py.File(p, "a") as f:
        f.attrs["format"] = "something-else"
    with pytest.raises(StateError, match="format"):
        load_state(p)
    q = tmp_path / "nofmt.h5"
    with h5py.File(q, "w") as f:
        f.create_dataset("x", data=[1])
    with pytest.raises(StateError, match="format"):
        load_state(q)
    txt = tmp_path / "text.h5"
    txt.write_text("not hdf5")
    with pytest.raises(StateError, match="HDF5"):
        load_state(txt)
    with pytest.raises(FileNotFoundError, match="nope.h5"):
        load_state(tmp_path / "nope.h5")


@pytest.mark.parametrize(
    "field,value,match",
    [
        ("grains/radius", np.array([1e-3, -1e-3]), "radius"),
        ("grains/position", np.array([[np.nan, 1e-3, 1e-3], [3e-3, 3e-3, 3e-3]]), "position"),
        ("grains/position", np.array([[1e-3, 1e-3, 1e-3], [2.7e-3, 1e-3, 1e-3]]), "overlap"),
    ],
)
def test_bad_physics_rejected(tmp_path, field, value, match):
    p = tmp_path / "bad.h5"
    write_minimal(p, {field: value})
    with pytest.raises(StateError, match=match) as e:
        load_state(p)
    assert str(p) in str(e.value)


# ------------------------------------------------------------------ writing safely
def test_never_overwrites_unless_asked(tmp_path):
    p = tmp_path / "s.h5"
    s = tiny_state()
    save_state(s, p)
    before = p.read_bytes()
    s2 = s.copy()
    s2.time = 9.0
    with pytest.raises(FileExistsError, match="overwrite"):
        save_state(s2, p)
    assert p.read_bytes() == before
    save_state(s2, p, overwrite=True)
    assert load_state(p).time == 9.0


def test_interrupted_write_keeps_old_file(tmp_path):
    p = tmp_path / "s.h5"
    save_state(tiny_state(), p)
    before = p.read_bytes()
    with pytest.raises(KeyboardInterrupt):
        with atomic_h5(p, overwrite=True) as f:
            f.create_dataset("junk", data=np.zeros(10))
            raise KeyboardInterrupt
    assert p.read_bytes() == before
    assert os.listdir(tmp_path) == ["s.h5"]


def test_invalid_state_not_written(tmp_path):
    s = tiny_state()
    s.radius[0] = -1.0
    with pytest.raises(StateError, match="radius"):
        save_state(s, tmp_path / "s.h5")
    assert not (tmp_path / "s.h5").exists()


def test_dense_500_loads():
    s = load_state(DENSE_500)
    assert s.n == 500 and abs(s.solid_fraction - 0.635) < 0.002
    assert s.contact_model.friction == 0.3 and s.contact_model.damping_ratio == 0.5
    assert s.extras["cell/stress"].shape == (3, 3)


# ------------------------------------------------------------------ trajectories
def test_trajectory_ragged_contacts(tmp_path):
    from openmm_gran.files.trajectory import TrajectoryWriter, n_frames, read_frame

    p = tmp_path / "t.h5"
    n = 5
    rng = np.random.default_rng(0)
    frames = []
    with h5py.File(p, "w") as f:
        w = TrajectoryWriter(f, n, every=10, dt=1e-7)
        for k, nc in enumerate([3, 0, 2]):
            x, v, o = (rng.normal(size=(n, 3)) for _ in range(3))
            c = {
                "pairs": rng.integers(0, n, size=(nc, 2)),
                "image": rng.integers(-1, 2, size=(nc, 3)),
                "normal_force": rng.random(nc),
                "tangential_force": rng.normal(size=(nc, 3)),
                "overlap": rng.random(nc) * 1e-6,
            }
            w.append(k * 1e-6, x, v, o, c)
            frames.append((x, v, o, c))
        assert w.frames == 3
    with h5py.File(p, "r") as f:
        g = f["trajectory"]
        assert g.attrs["dt"] == 1e-7 and g.attrs["every"] == 10
        assert g["position"].shape == (3, n, 3) and g["position"].chunks is not None
        assert g["position"].compression == "gzip"
        assert list(g["contacts/offsets"][:]) == [0, 3, 3, 5]
        assert g["contacts/pairs"].shape == (5, 2)
        assert g["contacts/tangential_force"].shape == (5, 3)
        assert g["contacts/overlap"].shape == (5,)
        assert list(g["step"][:]) == [0, 10, 20]
    assert n_frames(p) == 3
    for k, (x, v, o, c) in enumerate(frames):
        fr = read_frame(p, k)
        assert fr["time"] == k * 1e-6
        assert np.array_equal(fr["position"], x) and np.array_equal(fr["velocity"], v)
        assert np.array_equal(fr["angular_velocity"], o)
        for key in c:
            assert np.array_equal(fr["contacts"][key], c[key]), key
    assert read_frame(p, -1)["time"] == 2e-6
    with pytest.raises(IndexError):
        read_frame(p, 3)


def test_state_file_with_trajectory_still_loads(tmp_path):
    from openmm_gran.files.state_file import write_state
    from openmm_gran.files.trajectory import TrajectoryWriter

    s = tiny_state(n_extra=False)
    p = tmp_path / "st.h5"
    with atomic_h5(p) as f:
        w = TrajectoryWriter(f, s.n, 1, 1e-7)
        w.append(0.0, s.position, s.velocity, s.angular_velocity)
        write_state(f, s)
    t = load_state(p)
    assert_same(s, t)
    assert not any(k.startswith("trajectory") for k in t.extras)


# ------------------------------------------------------------------ rerun
def test_rerun_recording(tmp_path):
    from openmm_gran.files.recording import Recorder

    p = tmp_path / "r.rrd"
    s = tiny_state()
    rec = Recorder(p, cell=s.cell)
    for k in range(3):
        t = k * 1e-6
        rec.log_grains(t, s.position, s.radius, colors_by="coordination", lengths=s.lengths)
        rec.log_grains(t, s.position, s.radius, colors_by="speed", velocities=s.velocity)
        ends = np.stack([s.position[[0, 0]], s.position[[1, 2]]], axis=1)
        rec.log_force_network(t, ends, np.array([0.1, 0.3]))
        rec.log_scalars(t, kinetic_energy=1e-9 * k, pressure=1e5)
    rec.log_vectors("mode0", s.position, s.velocity)
    rec.close()
    assert p.exists() and p.stat().st_size > 0
    with pytest.raises(FileExistsError):
        Recorder(p)
    from helpers import rrd_reader

    summary = str(rrd_reader()(str(p)).store().summary())
    for entity in ("/grains", "/contacts/forces", "/scalars/pressure", "/vectors/mode0", "/cell"):
        assert entity in summary
