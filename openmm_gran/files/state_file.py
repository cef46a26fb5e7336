"""Reading and writing state files (``openmm-gran/state`` version 1, HDF5, SI units).

The layout is specified in ``docs/FORMATS.md`` (section 1)::

    /                          attrs format, version, time, step (+ extras as attrs)
    /grains/{radius, position, velocity, angular_velocity, material, fixed}
    /materials/{young_modulus, poisson_ratio, density}
    /cell/matrix (+ /cell/stress and other measured extras)
    /contact_model             attrs friction, damping_ratio, tangential
    /contacts/{pairs, image, tangential_force} (+ normal_force, overlap ...)

``load_state`` accepts every optional item absent and fills the documented default; it
refuses an attribute of /contact_model or a sub-model name that this reader does not know
(naming it: a contact law the code cannot build is not silently replaced by another), and a
damaged file (HDF5 errors while reading) with a one-line StateError naming the item;
``save_state`` never replaces an existing file unless asked to, and writes through a
temporary file in the destination directory renamed into place, so that an interrupted
write never leaves a truncated file nor destroys the previous one.

Extras (``State.extras``): a key with a slash (``"cell/stress"``) is a dataset at that path;
a key without a slash (``"kappa"``, ``"source"``) is an attribute of the root group; a dict
(``"dimensionless": {"kappa": ...}``) is a group whose attributes are its items. Any
dataset or root attribute that the reader does not know is returned in ``extras`` the same
way, so files round-trip. ``/trajectory`` (see :mod:`openmm_gran.files.trajectory`) and the
engine snapshot of checkpoints (:mod:`openmm_gran.engine.snapshot`) are skipped.

2D files (docs/FORMATS.md section 5): root attribute ``dimension = 2`` (absent: 3);
position, velocity (N, 2), angular_velocity (N,), cell (2, 2), contacts image and
tangential_force (Nc, 2); /materials/density is an areal density (kg/m^2) and
young_modulus, poisson_ratio are optional (NaN when absent: the 2D law's parameters are in
/contact_model: normal = "linear", normal_stiffness K_N in N/m, tangential_ratio ...).
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path
from typing import TYPE_CHECKING

import h5py
import numpy as np

from openmm_gran.contact.registry import ROLES, file_attributes
from openmm_gran.state.state import ContactModel, Contacts, Materials, State, StateError

if TYPE_CHECKING:  # the annotations only
    from collections.abc import Callable, Iterator

FORMAT = "openmm-gran/state"
VERSION = 1

_ROOT_ATTRS = ("format", "version", "time", "step", "dimension")
_KNOWN = {
    "grains/radius",
    "grains/position",
    "grains/velocity",
    "grains/angular_velocity",
    "grains/material",
    "grains/fixed",
    "materials/young_modulus",
    "materials/poisson_ratio",
    "materials/density",
    "cell/matrix",
    "contacts/pairs",
    "contacts/image",
    "contacts/tangential_force",
}
_SKIP_GROUPS = ("trajectory", "engine_snapshot")  # snapshot: openmm_gran.engine.snapshot


# ------------------------------------------------------------------------ reading
#: optional float attributes of /contact_model (SI: N/m, rad, m^3, -), with ContactModel's
#: defaults when absent
#: (the parameters the sub-models declare: openmm_gran.contact.registry)
_MODEL_FLOATS = file_attributes()
#: string attributes of /contact_model naming a sub-model, with the names this code builds
_MODEL_CHOICES = {role: tuple(table) for role, table in ROLES.items()}
#: every attribute of /contact_model this reader knows (any other one is refused)
_MODEL_ATTRS = ("friction", "damping_ratio") + tuple(_MODEL_CHOICES) + _MODEL_FLOATS


#: what h5py raises on a damaged file (bad object headers, B-trees, heaps, checksums)
_H5_ERRORS = (OSError, KeyError, RuntimeError, ValueError, TypeError, IndexError)


@contextlib.contextmanager
def h5_errors(name: str | Path, item: str | None = None) -> Iterator[None]:
    """Turn the errors h5py raises on a damaged file into one StateError naming the file
    (and the ``item`` being read, when given); a StateError passes unchanged."""
    try:
        yield
    except StateError:
        raise
    except _H5_ERRORS as e:
        what = f" while reading {item}" if item else ""
        raise StateError(
            f"{name}: damaged or unreadable HDF5 file{what} ({type(e).__name__}: {_one_line(e)})"
        ) from None


def _one_line(e) -> str:
    text = str(e).strip().strip("'\"")
    return " ".join(text.split()) or "no message"


def load_state(path: str | Path, validate: bool = True) -> State:
    """Read a state file; raise StateError naming the file and field on any problem.

    FileNotFoundError if the file does not exist. With ``validate`` (default) the state is
    checked by :meth:`State.validate` (positive radii, finite values, overlaps...).
    """
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such file")
    if path.is_dir():
        raise StateError(f"{path}: is a directory, not a state file")
    try:
        f = h5py.File(path, "r")
    except OSError as e:
        raise StateError(f"{path}: not a readable HDF5 file ({e})") from None
    with f, h5_errors(path):
        state = read_state(f, name=str(path))
    if validate:
        try:
            state.validate()
        except StateError as e:
            raise StateError(f"{path}: {e}") from None
    return state


def read_state(root: h5py.Group, name: str = "<hdf5>") -> State:
    """Read a state from an open HDF5 file or group (no validation of the physics).

    StateError naming the item on a missing, malformed or unknown item, and on a damaged
    file (:func:`h5_errors`)."""
    with h5_errors(name):
        return _read_state(root, name)


def _read_state(root, name):
    """One reader per group of the file (FORMATS §1), in the order of their checks."""
    with h5_errors(name, "the root attributes"):
        attrs = dict(root.attrs.items())
    time, step, dim = _read_header(attrs, name)
    where = " (dimension = 2)" if dim == 2 else ""
    grains = _read_grains(root, name, dim, where)
    materials = _read_materials(root, name, dim)
    cell = _read_cell(root, name, dim, where)
    cm = _read_contact_model(root, name)
    contacts = _read_contacts(root, name, dim, where, grains["position"], cell)
    extras = _read_extras(root, name, attrs)
    _check_rolling_history(extras, len(contacts.pairs), name)
    walls_items = _read_walls(root, name, extras)
    return State(
        cell=cell,
        materials=materials,
        contact_model=cm,
        contacts=contacts,
        time=float(time),
        step=step,
        extras=extras,
        dimension=dim,
        **grains,
        **walls_items,
    )


def _read_header(attrs, name):
    """The root attributes format, version, time, step and dimension."""
    fmt = _attr_str(attrs.get("format"))
    if fmt is None:
        raise StateError(
            f"{name}: missing root attribute 'format' (expected {FORMAT!r}); "
            "not an openmm-gran state file"
        )
    if fmt != FORMAT:
        raise StateError(f"{name}: attribute format is {fmt!r}, expected {FORMAT!r}")
    if "version" not in attrs:
        raise StateError(f"{name}: missing root attribute 'version' (expected {VERSION})")
    try:
        version = int(np.asarray(attrs["version"]).reshape(()))
    except (TypeError, ValueError):
        raise StateError(
            f"{name}: attribute version is {attrs['version']!r}, expected the integer {VERSION}"
        ) from None
    if version != VERSION:
        raise StateError(
            f"{name}: unsupported state format version {version} "
            f"(this reader knows version {VERSION})"
        )
    time = _attr_float(attrs, "time", 0.0, name, "/")
    step = _attr_float(attrs, "step", 0, name, "/")
    if step != int(step):
        raise StateError(f"{name}: attribute step must be an integer, got {step}")
    dim = _attr_float(attrs, "dimension", 3, name, "/")
    if dim not in (2, 3):
        raise StateError(f"{name}: root attribute dimension is {dim:g}, expected 2 or 3")
    return time, int(step), int(dim)


def _read_grains(root, name, dim, where):
    """/grains: the State's per-grain keyword arguments."""
    radius = _dataset(root, "grains/radius", name, required=True, ndim=1)
    n = len(radius)
    position = _dataset(root, "grains/position", name, required=True, shape=(n, dim), where=where)
    velocity = _dataset(root, "grains/velocity", name, shape=(n, dim), where=where)
    omega = _dataset(
        root, "grains/angular_velocity", name, shape=(n, 3) if dim == 3 else (n,), where=where
    )
    material = _dataset(root, "grains/material", name, shape=(n,), kind="int")
    fixed = _dataset(root, "grains/fixed", name, shape=(n,), kind="bool")
    return dict(
        radius=radius,
        position=position,
        velocity=velocity,
        angular_velocity=omega,
        material=material,
        fixed=fixed,
    )


def _read_materials(root, name, dim):
    """/materials (in 2D E and nu are optional: the 2D law's parameters are in
    /contact_model)."""
    if dim == 3:
        E = _dataset(root, "materials/young_modulus", name, required=True, ndim=1)
        m = len(E)
        nu = _dataset(root, "materials/poisson_ratio", name, required=True, shape=(m,))
        rho = _dataset(root, "materials/density", name, required=True, shape=(m,))
    else:
        rho = _dataset(root, "materials/density", name, required=True, ndim=1)
        m = len(rho)
        E = _dataset(root, "materials/young_modulus", name, shape=(m,))
        nu = _dataset(root, "materials/poisson_ratio", name, shape=(m,))
        E = np.full(m, np.nan) if E is None else E
        nu = np.full(m, np.nan) if nu is None else nu
    return Materials(E, nu, rho)


def _read_cell(root, name, dim, where):
    """/cell/matrix."""
    return _dataset(root, "cell/matrix", name, required=True, shape=(dim, dim), where=where)


def _read_contact_model(root, name):
    """/contact_model's attributes (absent: the default ContactModel)."""
    cm = ContactModel()
    if not _exists(root, "contact_model", name):
        return cm
    with h5_errors(name, "/contact_model"):
        g = root["contact_model"]
        if not isinstance(g, h5py.Group):
            raise StateError(
                f"{name}: /contact_model is a dataset, expected a group with attributes"
            )
        ga = dict(g.attrs.items())
    unknown = sorted(k for k in ga if k not in _MODEL_ATTRS)
    if unknown:
        raise StateError(
            f"{name}: /contact_model has attribute{'s' if len(unknown) > 1 else ''} "
            f"{', '.join(unknown)} that this version does not know (it knows "
            f"{', '.join(_MODEL_ATTRS)}); a sub-model or parameter it cannot build "
            "is refused rather than ignored"
        )
    subs = {}
    for key, choices in _MODEL_CHOICES.items():
        v = ga.get(key)
        if v is None:
            subs[key] = getattr(cm, key)
            continue
        text = _attr_str(v)
        if not isinstance(text, str) or text not in choices:
            raise StateError(
                f"{name}: attribute {key} of /contact_model is {text!r}: "
                f"not a {key} sub-model this version knows "
                f"({', '.join(choices)})"
            )
        subs[key] = text
    cm = ContactModel(
        friction=_attr_float(ga, "friction", cm.friction, name, "/contact_model"),
        damping_ratio=_attr_float(ga, "damping_ratio", cm.damping_ratio, name, "/contact_model"),
        **subs,
        **{k: _attr_float(ga, k, getattr(cm, k), name, "/contact_model") for k in _MODEL_FLOATS},
    )
    if np.isnan(cm.tangential_ratio):  # "not set" written as NaN: Mindlin's value
        cm.tangential_ratio = 0.0
    return cm


def _read_contacts(root, name, dim, where, position, cell):
    """/contacts: pairs, periodic images and tangential forces (the history)."""
    if not _exists(root, "contacts/pairs", name):
        for other in ("contacts/image", "contacts/tangential_force"):
            if _exists(root, other, name):
                raise StateError(f"{name}: /{other} is present but /contacts/pairs is missing")
        return Contacts()
    n = len(position)
    pairs = _dataset(root, "contacts/pairs", name, required=True, ndim=2, kind="int")
    nc = len(pairs)
    if pairs.shape[1] != 2:
        raise StateError(f"{name}: /contacts/pairs has shape {pairs.shape}, expected ({nc}, 2)")
    image = _dataset(root, "contacts/image", name, shape=(nc, dim), kind="int", where=where)
    if image is None:
        # not stored: the nearest image of j for the stored positions
        if nc and (pairs.min() < 0 or pairs.max() >= n):
            raise StateError(f"{name}: /contacts/pairs refers to grains outside 0..{n - 1}")
        d = position[pairs[:, 1]] - position[pairs[:, 0]]
        image = -np.rint(d / np.diag(cell)).astype(np.int64)
    tf = _dataset(root, "contacts/tangential_force", name, shape=(nc, dim), where=where)
    return Contacts(pairs, image, np.zeros((nc, dim)) if tf is None else tf)


def _read_extras(root, name, attrs):
    """Every root attribute, dataset and group attribute the format does not name, kept
    in State.extras (/trajectory and the engine snapshot are read by their own modules)."""
    extras = {key: _attr_value(value) for key, value in attrs.items() if key not in _ROOT_ATTRS}

    def visit(p, obj):
        if isinstance(obj, h5py.Dataset) and p not in _KNOWN:
            extras[p] = obj[()]
        elif isinstance(obj, h5py.Group) and p != "contact_model" and len(obj.attrs):
            extras[p] = {k: _attr_value(v) for k, v in obj.attrs.items()}

    with h5_errors(name, "the list of items"):
        top = list(root.keys())
    for key in (k for k in top if k not in _SKIP_GROUPS):
        with h5_errors(name, f"/{key}"):
            obj = root[key]
            visit(key, obj)
            if isinstance(obj, h5py.Group):
                obj.visititems(lambda p, o, key=key: visit(f"{key}/{p}", o))
    return extras


#: the rolling and twisting history of the contacts (docs/FORMATS.md): shape per contact
ROLLING_HISTORY = {"contacts/rolling_displacement": (3,), "contacts/twist_angle": ()}


def _check_rolling_history(extras: dict, nc: int, name) -> None:
    """Refuse a /contacts/rolling_displacement that is not (Nc, 3) or a /contacts/twist_angle
    that is not (Nc,) floats, finite (one line naming it); they stay in ``extras``, aligned
    with /contacts/pairs (the engine reads them there)."""
    for key, tail in ROLLING_HISTORY.items():
        if key not in extras:
            continue
        a = np.asarray(extras[key])
        want = (nc,) + tail
        if a.shape != want or a.dtype.kind not in "fi":
            raise StateError(
                f"{name}: /{key} has shape {a.shape} ({a.dtype}), expected "
                f"{want} floats (one row per contact of /contacts/pairs)"
            )
        if not np.all(np.isfinite(a)):
            raise StateError(f"{name}: /{key} has non-finite values")
        extras[key] = a.astype(np.float64)


def _exists(root, path, name) -> bool:
    with h5_errors(name, f"/{path}"):
        return path in root


def _dataset(root, path, name, required=False, shape=None, ndim=None, kind="float", where=""):
    if not _exists(root, path, name):
        if required:
            raise StateError(f"{name}: required dataset /{path} is missing")
        return None
    with h5_errors(name, f"/{path}"):
        obj = root[path]
        if not isinstance(obj, h5py.Dataset):
            raise StateError(f"{name}: /{path} is a group, expected a dataset")
        a = np.asarray(obj[()])
    if shape is not None and a.shape != tuple(shape):
        raise StateError(f"{name}: /{path} has shape {a.shape}, expected {tuple(shape)}{where}")
    if ndim is not None and a.ndim != ndim:
        raise StateError(f"{name}: /{path} has shape {a.shape}, expected {ndim} dimension(s)")
    if kind == "float":
        if not (np.issubdtype(a.dtype, np.floating) or np.issubdtype(a.dtype, np.integer)):
            raise StateError(f"{name}: /{path} has type {a.dtype}, expected numbers")
        return a.astype(np.float64, copy=False)
    if kind == "int":
        if np.issubdtype(a.dtype, np.floating):
            if a.size and (not np.all(np.isfinite(a)) or np.any(a != np.round(a))):
                raise StateError(f"{name}: /{path} must hold integers")
        elif not np.issubdtype(a.dtype, np.integer) and a.dtype != bool:
            raise StateError(f"{name}: /{path} has type {a.dtype}, expected integers")
        return a.astype(np.int64)
    if kind == "bool":
        if a.dtype != bool and not np.issubdtype(a.dtype, np.integer):
            raise StateError(f"{name}: /{path} has type {a.dtype}, expected booleans")
        return a.astype(bool)
    raise AssertionError(kind)


def _attr_str(v):
    if v is None:
        return None
    if isinstance(v, bytes):
        return v.decode()
    if isinstance(v, np.ndarray) and v.size == 1:
        return _attr_str(v.reshape(()).item())
    return str(v)


def _attr_float(attrs, key, default, name, where):
    if key not in attrs:
        return default
    v = attrs[key]
    try:
        return float(np.asarray(v, dtype=np.float64).reshape(()))
    except (TypeError, ValueError):
        raise StateError(
            f"{name}: attribute {key} of {where} is {v!r}, expected a number"
        ) from None


def _attr_value(v):
    if isinstance(v, bytes):
        return v.decode()
    if isinstance(v, np.generic):
        return v.item()
    return v


# ------------------------------------------------------------------------ writing
@contextlib.contextmanager
def atomic_h5(
    path: str | Path, overwrite: bool = False, durable: bool = False
) -> Iterator[h5py.File]:
    """Context manager yielding a new HDF5 file that appears at ``path`` only on success.

    The file is written under a temporary name ``.NAME.<random>.tmp`` in the same
    directory and renamed into place when the block exits normally; on an exception the
    temporary file is removed and ``path`` is untouched. FileExistsError if ``path``
    exists and not ``overwrite`` (checked both before and after the block). A process
    killed outright (SIGKILL) leaves the temporary file behind: HDF5 holds a lock on it
    while it is open, so :func:`remove_stale_temporaries` can tell it from the file of a
    live writer. ``durable``: fsync the file before the rename and the directory after
    it, so that the new file survives a power loss too (checkpoints).
    """
    path = Path(path)
    check_writable(path, overwrite)
    directory = path.parent if str(path.parent) else Path(".")
    fd, tmp = tempfile.mkstemp(dir=directory, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    try:
        with h5py.File(tmp, "w") as f:
            yield f
        if durable:
            fsync_path(tmp)
        _commit(tmp, path, overwrite)
        if durable:
            fsync_path(directory)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def fsync_path(path: str | Path) -> None:
    """fsync a file or a directory (its entries) by name; a no-op where the system does
    not allow it (directories on some file systems)."""
    flags = os.O_RDONLY | getattr(os, "O_DIRECTORY", 0) if Path(path).is_dir() else os.O_RDONLY
    try:
        fd = os.open(path, flags)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def stale_temporaries(path: str | Path) -> list[Path]:
    """Temporary files ``.NAME.<random>.tmp`` of writes of ``path`` (see :func:`atomic_h5`)
    that no live process holds: leftovers of a killed writer. A file still locked (an HDF5
    writer holds its file locked while it is open) is left out. Without ``fcntl``
    (Windows) nothing is reported."""
    try:
        import fcntl
    except ImportError:  # pragma: no cover
        return []
    path = Path(path)
    directory = path.parent if str(path.parent) else Path(".")
    out = []
    for cand in sorted(directory.glob(f".{glob_escape(path.name)}.*.tmp")):
        if not cand.is_file():
            continue
        try:
            fd = os.open(cand, os.O_RDONLY)
        except OSError:
            continue
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            continue  # locked: a live writer
        else:
            out.append(cand)
        finally:
            os.close(fd)
    return out


def remove_stale_temporaries(
    path: str | Path, log: Callable[[str], None] | None = None
) -> list[Path]:
    """Remove :func:`stale_temporaries` of ``path``; ``log(message)`` is told about each
    (e.g. a print to stderr). Returns the removed paths."""
    removed = []
    for cand in stale_temporaries(path):
        try:
            size = cand.stat().st_size
            cand.unlink()
        except OSError:
            continue
        removed.append(cand)
        if log is not None:
            log(
                f"removed {cand}: temporary file ({size} bytes) of an earlier write of "
                f"{Path(path).name} that was killed before it completed"
            )
    return removed


def glob_escape(name: str) -> str:
    import glob

    return glob.escape(name)


def check_writable(path: str | Path, overwrite: bool = False) -> None:
    """Raise FileExistsError (or FileNotFoundError for a missing directory) early."""
    path = Path(path)
    if path.is_dir():
        raise FileExistsError(f"{path}: is a directory")
    if path.exists() and not overwrite:
        raise FileExistsError(
            f"{path}: file exists; refusing to replace it (pass overwrite=True / --overwrite)"
        )
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        raise FileNotFoundError(f"{path}: directory {parent} does not exist")


def _commit(tmp, path: Path, overwrite: bool) -> None:
    os.chmod(tmp, 0o666 & ~_umask())
    if overwrite:
        os.replace(tmp, path)
        return
    try:
        os.link(tmp, path)  # atomic and never clobbers an existing file
    except FileExistsError:
        raise FileExistsError(
            f"{path}: file appeared while writing; refusing to replace "
            "it (pass overwrite=True / --overwrite)"
        ) from None
    except OSError:  # file system without hard links
        if path.exists():
            raise FileExistsError(f"{path}: file exists; refusing to replace it") from None
        os.replace(tmp, path)
        return
    os.unlink(tmp)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def save_state(
    state: State,
    path: str | Path,
    overwrite: bool = False,
    validate: bool = True,
    durable: bool = False,
) -> None:
    """Write ``state`` to ``path`` atomically; FileExistsError if it exists (unless
    ``overwrite``). With ``validate`` (default) an invalid state raises StateError and
    nothing is written. ``durable``: fsync before and after the rename (checkpoints)."""
    if validate:
        state.validate()
    with atomic_h5(path, overwrite=overwrite, durable=durable) as f:
        write_state(f, state)


def write_state(root: h5py.Group, state: State) -> None:
    """Write ``state`` into an open, empty HDF5 file or group (float64 exact)."""
    root.attrs["format"] = FORMAT
    root.attrs["version"] = np.int64(VERSION)
    root.attrs["time"] = np.float64(state.time)
    root.attrs["step"] = np.int64(state.step)
    dim = int(getattr(state, "dimension", 3))
    if dim == 2:
        root.attrs["dimension"] = np.int64(2)  # absent = 3 (docs/FORMATS.md section 5)
    g = root.require_group("grains")
    g.create_dataset("radius", data=np.asarray(state.radius, np.float64))
    g.create_dataset("position", data=np.asarray(state.position, np.float64))
    g.create_dataset("velocity", data=np.asarray(state.velocity, np.float64))
    g.create_dataset("angular_velocity", data=np.asarray(state.angular_velocity, np.float64))
    g.create_dataset("material", data=np.asarray(state.material, np.int64))
    g.create_dataset("fixed", data=np.asarray(state.fixed, bool))
    g = root.require_group("materials")
    for key in ("young_modulus", "poisson_ratio"):
        a = np.asarray(getattr(state.materials, key), float)
        if dim == 3 or np.all(np.isfinite(a)):  # 2D: absent when not given
            g.create_dataset(key, data=a)
    g.create_dataset("density", data=np.asarray(state.materials.density, float))
    g = root.require_group("cell")
    g.create_dataset("matrix", data=np.asarray(state.cell, np.float64))
    g = root.require_group("contact_model")
    g.attrs["friction"] = np.float64(state.contact_model.friction)
    g.attrs["damping_ratio"] = np.float64(state.contact_model.damping_ratio)
    for role in _MODEL_CHOICES:
        g.attrs[role] = str(getattr(state.contact_model, role))
    for k in _MODEL_FLOATS:
        g.attrs[k] = np.float64(getattr(state.contact_model, k))
    c = state.contacts
    g = root.require_group("contacts")
    g.create_dataset("pairs", data=np.asarray(c.pairs, np.int64).reshape(-1, 2))
    g.create_dataset("image", data=np.asarray(c.image, np.int64).reshape(-1, dim))
    g.create_dataset(
        "tangential_force", data=np.asarray(c.tangential_force, np.float64).reshape(-1, dim)
    )
    _write_walls(root, state)
    for key, value in (state.extras or {}).items():
        key = str(key).strip("/")
        if not key:
            continue
        if key.split("/")[0] in _SKIP_GROUPS or key in _KNOWN:
            continue  # never let an extra shadow a state field or the trajectory
        if isinstance(value, dict):
            # e.g. "dimensionless": {"kappa": ..., "inertial_number": ...} -> group attrs
            if key == "contact_model":
                continue
            g = root.require_group(key)
            for k, v in value.items():
                if v is not None:
                    g.attrs[str(k)] = _to_h5(v)
        elif "/" in key:
            if key in root:
                del root[key]
            root.create_dataset(key, data=_to_h5(value))
        elif key in _ROOT_ATTRS:
            continue
        else:
            root.attrs[key] = _to_h5(value)


#: the items of docs/FORMATS.md "Gravity and walls" (read by `_read_walls`, not extras)
_WALL_ITEMS = (
    "cell/gravity",
    "cell/periodic",
    "walls/axis",
    "walls/position",
    "walls/side",
    "walls/material",
    "walls/velocity",
    "walls/stress",
    "walls/contacts/pairs",
    "walls/contacts/tangential_force",
)


def _read_walls(root, name, extras) -> dict:
    """The optional gravity, periodic and wall items as State keyword arguments (absent
    items: None, the state is then as before); removed from ``extras``."""
    from openmm_gran.engine.walls import Walls

    for key in _WALL_ITEMS:
        extras.pop(key, None)
    out = {
        "gravity": _dataset(root, "cell/gravity", name, shape=(3,)),
        "periodic": _dataset(root, "cell/periodic", name, shape=(3,), kind="bool"),
    }
    if not _exists(root, "walls", name):
        return out
    axis = _dataset(root, "walls/axis", name, required=True, ndim=1, kind="int")
    w = len(axis)
    get = lambda key, kind="float": _dataset(  # noqa: E731
        root, f"walls/{key}", name, shape=(w,), kind=kind
    )
    position = _dataset(root, "walls/position", name, required=True, shape=(w,))
    side = _dataset(root, "walls/side", name, required=True, shape=(w,), kind="int")
    material = get("material", "int")
    pairs = _dataset(root, "walls/contacts/pairs", name, ndim=2, kind="int")
    pairs = np.zeros((0, 2), np.int64) if pairs is None else pairs
    if pairs.shape[1] != 2:
        raise StateError(
            f"{name}: /walls/contacts/pairs has shape {pairs.shape}, expected ({len(pairs)}, 2)"
        )
    tf = _dataset(root, "walls/contacts/tangential_force", name, shape=(len(pairs), 3))
    out["walls"] = Walls(
        axis,
        position,
        side,
        np.zeros(w, np.int64) if material is None else material,
        get("velocity"),
        get("stress"),
        pairs,
        np.zeros((len(pairs), 3)) if tf is None else tf,
    )
    return out


def _write_walls(root, state) -> None:
    """Write the gravity, periodic and wall items that the state has (none: nothing)."""
    if state.gravity is not None:
        root.require_group("cell").create_dataset(
            "gravity", data=np.asarray(state.gravity, np.float64).reshape(3)
        )
    if state.periodic is not None:
        root.require_group("cell").create_dataset(
            "periodic", data=np.asarray(state.periodic, bool).reshape(3)
        )
    w = state.walls
    if w is None:
        return
    g = root.require_group("walls")
    g.create_dataset("axis", data=np.asarray(w.axis, np.int64))
    g.create_dataset("position", data=np.asarray(w.position, np.float64))
    g.create_dataset("side", data=np.asarray(w.side, np.int64))
    g.create_dataset("material", data=np.asarray(w.material, np.int64))
    g.create_dataset("velocity", data=np.asarray(w.velocity, np.float64))
    g.create_dataset("stress", data=np.asarray(w.stress, np.float64))
    c = g.require_group("contacts")
    c.create_dataset("pairs", data=np.asarray(w.contact_pairs, np.int64).reshape(-1, 2))
    c.create_dataset(
        "tangential_force", data=np.asarray(w.tangential_force, np.float64).reshape(-1, 3)
    )


def _to_h5(value):
    if isinstance(value, str):
        return value
    a = np.asarray(value)
    if a.dtype == object:
        raise StateError(f"cannot store extra of type {type(value).__name__} in HDF5")
    return a
