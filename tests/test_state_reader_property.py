"""Property-based tests of the state-file reader (openmm_gran.files.state_file.load_state,
hypothesis).

From a valid small file (3D spheres or 2D disks, every item of docs/FORMATS.md present),
one item is dropped, reshaped, retyped, given a bad value, replaced by a group, or an
unknown /contact_model attribute is added, or bytes of the file are overwritten. Whatever
the change, the reader either loads the file (the change was harmless: an optional item
dropped, bytes in data that stay valid) or raises one StateError: a single line that names
the file and the item. Never another exception (a traceback at the command line).
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import h5py
import numpy as np
import pytest

hypothesis = pytest.importorskip("hypothesis")  # in the test extra of pyproject.toml
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from openmm_gran.files.state_file import load_state  # noqa: E402
from openmm_gran.state.state import StateError  # noqa: E402

SETTINGS = settings(
    max_examples=150,
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.too_slow],
)

R = 1e-3


def base(dim):
    """(datasets, root attrs, /contact_model attrs) of a valid file: three grains in a
    periodic row, touching by 1 um, with their contacts."""
    x = np.array([[1.0, 2.0, 2.0], [2.999, 2.0, 2.0], [4.998, 2.0, 2.0]]) * 1e-3
    cell = np.diag([5.997e-3, 4e-3, 4e-3])
    pairs = np.array([[0, 1], [1, 2], [0, 2]])
    image = np.array([[0, 0, 0], [0, 0, 0], [-1, 0, 0]])
    d = {
        "grains/radius": np.full(3, R),
        "grains/position": x[:, :dim],
        "grains/velocity": np.zeros((3, dim)),
        "grains/angular_velocity": np.zeros((3, 3)) if dim == 3 else np.zeros(3),
        "grains/material": np.zeros(3, np.int64),
        "grains/fixed": np.zeros(3, bool),
        "materials/density": np.array([2500.0 if dim == 3 else 1.0]),
        "cell/matrix": cell[:dim, :dim],
        "contacts/pairs": pairs,
        "contacts/image": image[:, :dim],
        "contacts/tangential_force": np.zeros((3, dim)),
    }
    root = {"format": "openmm-gran/state", "version": 1, "time": 0.5, "step": 10}
    if dim == 3:
        d["materials/young_modulus"] = np.array([70e9])
        d["materials/poisson_ratio"] = np.array([0.3])
        cm = {
            "friction": 0.3,
            "damping_ratio": 0.5,
            "tangential": "mindlin",
            "cohesion": "none",
            "normal": "hertz",
        }
    else:
        root["dimension"] = 2
        cm = {
            "friction": 0.3,
            "damping_ratio": 0.5,
            "tangential": "linear",
            "cohesion": "none",
            "normal": "linear",
            "normal_stiffness": 1e5,
            "tangential_ratio": 0.5,
        }
    return d, root, cm


REQUIRED = {
    3: {
        "grains/radius",
        "grains/position",
        "materials/young_modulus",
        "materials/poisson_ratio",
        "materials/density",
        "cell/matrix",
    },
    2: {"grains/radius", "grains/position", "materials/density", "cell/matrix"},
}
#: a bad value for one entry of each dataset (the reader or State.validate refuses it)
BAD_VALUES = {
    "grains/radius": [0.0, -R, np.nan, np.inf],
    "grains/position": [np.nan, np.inf],
    "grains/velocity": [np.nan, -np.inf],
    "grains/angular_velocity": [np.nan],
    "grains/material": [-1, 7, 0.5],
    "materials/young_modulus": [-1.0, 0.0],
    "materials/poisson_ratio": [0.5, -1.0, 0.7],
    "materials/density": [0.0, -1.0, np.nan],
    "cell/matrix": [np.nan, -1e-3, 0.0],
    "contacts/pairs": [-1, 3, 99],
    "contacts/image": [0.5, np.nan],
    "contacts/tangential_force": [np.nan, np.inf],
}
#: bad values of the attributes
BAD_ATTRS = {
    "friction": [-0.1, np.nan, "abc"],
    "damping_ratio": [-1.0, "x"],
    "tangential": ["sds", "", 3.0],
    "cohesion": ["jkr"],
    "normal": ["dmt", "Hertz"],
    "tangential_ratio": [-1.0, "k"],
    "normal_stiffness": ["stiff"],
    "format": ["openmm-gran/trajectory", 1.0],
    "version": [2, "one", 0],
    "time": ["now"],
    "step": [1.5, "ten"],
    "dimension": [4, 1, "3D"],
}


def write(path, d, root, cm, group=None):
    with h5py.File(path, "w") as f:
        for k, v in root.items():
            f.attrs[k] = v
        for k, v in d.items():
            if k == group:
                f.create_group(k)
            else:
                f.create_dataset(k, data=v)
        g = f.require_group("contact_model")
        for k, v in cm.items():
            g.attrs[k] = v


def check_error(path, names):
    """load_state(path) is a StateError of one line naming the file and one of ``names``;
    returns the message."""
    try:
        load_state(path)
    except StateError as e:
        msg = str(e)
    else:
        pytest.fail(f"loaded although one of {names} is malformed")
    assert "\n" not in msg, msg
    assert str(path) in msg, msg
    assert any(n in msg for n in names), (names, msg)
    return msg


def tmpfile():
    fd, name = tempfile.mkstemp(suffix=".h5")
    os.close(fd)
    return Path(name)


@st.composite
def change(draw):
    dim = draw(st.sampled_from([3, 2]))
    d, root, cm = base(dim)
    kind = draw(st.sampled_from(["drop", "shape", "type", "value", "group", "attr", "unknown"]))
    return dim, d, root, cm, kind, draw(st.data())


@SETTINGS
@given(change())
def test_one_malformed_item_is_one_line_naming_it(case):
    dim, d, root, cm, kind, data = case
    path = tmpfile()
    try:
        if kind in ("drop", "shape", "type", "value", "group"):
            item = data.draw(st.sampled_from(sorted(d)), label="item")
        if kind == "drop":
            del d[item]
            write(path, d, root, cm)
            if item in REQUIRED[dim]:
                check_error(path, [item])
            elif item in ("contacts/pairs",):
                # image and forces without their pairs: refused, naming both
                check_error(path, ["contacts/pairs"])
            else:
                s = load_state(path)  # optional: the documented default
                assert s.n == 3 and s.dimension == dim
            return
        if kind == "shape":
            a = d[item]
            shape = data.draw(
                st.lists(st.integers(0, 4), min_size=0, max_size=3)
                .map(tuple)
                .filter(lambda s: s != a.shape),
                label="shape",
            )
            d[item] = np.ones(shape, a.dtype)
            write(path, d, root, cm)
            # a wrong shape is named where it shows: the item or one sized by it
            check_error(path, list(base(dim)[0]))
            return
        if kind == "type":
            d[item] = np.full(d[item].shape, b"x", dtype="S1") if d[item].ndim else b"x"
            write(path, d, root, cm)
            check_error(path, [item])
            return
        if kind == "value":
            values = BAD_VALUES.get(item)
            if values is None:  # grains/fixed: any value is a valid boolean
                return
            v = data.draw(st.sampled_from(values), label="value")
            fractional = isinstance(v, float) and not (np.isfinite(v) and v == int(v))
            a = np.array(d[item], dtype=float if fractional else d[item].dtype)
            if item == "cell/matrix":  # a diagonal entry (0 off the diagonal is valid)
                k = data.draw(st.integers(0, dim - 1), label="axis") * (dim + 1)
            else:
                k = data.draw(st.integers(0, a.size - 1), label="entry")
            a.reshape(-1)[k] = v
            d[item] = a
            write(path, d, root, cm)
            names = [item]
            if item == "contacts/pairs":
                names.append("contacts/image")
            check_error(path, names)
            return
        if kind == "group":
            write(path, d, root, cm, group=item)
            check_error(path, [item])
            return
        if kind == "attr":
            key = data.draw(st.sampled_from(sorted(BAD_ATTRS)), label="attr")
            v = data.draw(st.sampled_from(BAD_ATTRS[key]), label="value")
            if key in root or key in ("time", "step", "dimension"):
                root[key] = v
            else:
                cm[key] = v
            write(path, d, root, cm)
            names = [key]
            if key == "dimension":  # read as 3 or 2, the shapes then disagree
                names += list(d)
            check_error(path, names)
            return
        if kind == "unknown":
            key = data.draw(
                st.from_regex(r"[a-z][a-z_]{0,15}", fullmatch=True).filter(
                    lambda k: (
                        k not in BAD_ATTRS
                        and k not in ("surface_tension", "contact_angle", "bridge_volume")
                    )
                ),
                label="name",
            )
            text = st.text(st.characters(blacklist_characters="\x00"), max_size=5)
            cm[key] = data.draw(st.one_of(st.floats(allow_nan=False), text), label="value")
            write(path, d, root, cm)
            check_error(path, [key])
            return
    finally:
        path.unlink(missing_ok=True)


@pytest.fixture(scope="module")
def valid_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("valid") / "valid.h5"
    write(path, *base(3))
    load_state(path)
    return path


@SETTINGS
@given(offset=st.floats(0, 1), size=st.integers(1, 4096), fill=st.binary(min_size=1, max_size=64))
def test_overwritten_bytes_load_or_give_one_line(valid_file, offset, size, fill):
    """Bytes overwritten anywhere: the file loads (the bytes hit data that stays valid) or
    gives one StateError line naming the file; no other exception."""
    blob = bytearray(valid_file.read_bytes())
    start = int(offset * (len(blob) - 1))
    stop = min(len(blob), start + size)
    blob[start:stop] = (fill * (size // len(fill) + 1))[: stop - start]
    path = tmpfile()
    try:
        path.write_bytes(bytes(blob))
        try:
            load_state(path)
        except StateError as e:
            assert "\n" not in str(e) and str(path) in str(e), str(e)
    finally:
        path.unlink(missing_ok=True)
