"""Exchange with other tools: export to OVITO / ASE / ParaView, import LAMMPS packings.

Contract: docs/FORMATS.md, section 4 (``gran export`` and ``gran import``). All files are
in SI units (m, m/s, rad/s, N, kg/m^3), like the state files.

Export (:func:`export`) writes a state file, or every frame of its ``/trajectory``, as

* ``lammps-dump``: a LAMMPS text dump (``ITEM: TIMESTEP / TIME / NUMBER OF ATOMS /
  BOX BOUNDS pp pp pp / ATOMS``), one block per frame, with the columns
  ``id type x y z radius vx vy vz omegax omegay omegaz mass ix iy iz`` (ids 1..N in grain
  order, type = material + 1, mass in kg, positions wrapped into the box ``[0, L)`` with the
  periodic image flags ix iy iz of the unwrapped position, the cell as the box bounds). OVITO and
  ASE read it. The contact network goes to a LAMMPS *local* dump beside it
  (``FILE.contacts.dump`` for ``FILE.dump``): ``ITEM: NUMBER OF ENTRIES / ENTRIES id1 id2
  fx fy fz fn ftx fty ftz ft overlap``, one row per contact (force exerted by grain id1 on
  grain id2, N; fn the normal force, > 0 in compression; ft = |F_T|; overlap in m), which
  OVITO turns into bonds ("Load trajectory" modifier) for force-chain pictures;
* ``extxyz``: extended XYZ, one block per frame, comment line with ``Lattice=``,
  ``pbc="T T T"``, ``Time=`` (s), ``Step=`` and ``Properties=species:S:1:pos:R:3:
  radius:R:1:velocities:R:3:angular_velocity:R:3:material:I:1``. ASE only accepts element
  symbols as species, so material k is given the placeholder symbol of element k + 1
  (H for material 0, He for 1, ...); the true material index is the ``material`` column.
  Extended XYZ has no notion of bonds: contacts are not written in this format;
* ``vtu``: VTK unstructured grids (written by meshio) for ParaView: ``FILE.vtu`` with the
  grains as vertex cells and point data ``radius``, ``velocity``, ``angular_velocity``,
  ``material``, ``id``; ``FILE.contacts.vtu`` with one line cell per contact, from the
  centre of i to the centre of j *in its periodic image* (so that segments crossing the
  periodic boundary keep their length), with cell data ``normal_force`` (N),
  ``tangential_force`` (3, N), ``force`` (3, N, by i on j), ``overlap`` (m), ``id1``,
  ``id2``. A trajectory gives one pair of files per frame, ``FILE_frames/grains_KKKKKK.vtu``
  and ``contacts_KKKKKK.vtu``, and a ParaView collection ``FILE.pvd`` (``FILE`` is the
  ``--out`` name without its suffix) listing them with their times.

* ``lammps-data``: a LAMMPS data file (``atom_style sphere``, ``units si``) of one
  configuration: ``Atoms # sphere`` rows ``id type diameter density x y z ix iy iz`` and a
  ``Velocities`` section ``id vx vy vz omegax omegay omegaz``, for running the packing in
  LAMMPS (bench/lammps/in.b1.lmp) or reading it back with ``gran import``.

2D states (disks, ``dimension = 2``) are written in their planar embedding, the LAMMPS
``dimension 2`` convention: disks at z = 0, velocities with vz = 0, angular velocities
(0, 0, w), contact forces in the plane, and the box's z extent [-R_max, R_max] (LAMMPS
needs zlo < 0 < zhi in 2D; extended XYZ says ``pbc="T T F"``). The ``density`` column of
the LAMMPS data file is then the areal density (kg/m^2) and ``mass`` is rho_a pi R^2,
which is what LAMMPS assumes in 2D (run it with ``dimension 2`` and ``fix enforce2d``).

Contact forces: for a state, the contacts are those of
:func:`openmm_gran.analysis.measures.contact_network` (touching pairs, elastic Hertz normal force
from the overlap, tangential force from the stored history ``/contacts``). For a
trajectory, the forces stored per frame in ``/trajectory/contacts`` by the engine (damping
included); a trajectory written without contacts (``gran run --no-contacts``) exports no
contact files, and says so.

Import (:func:`import_lammps`): LAMMPS data files (``atom_style sphere``: Atoms columns
``id type diameter density x y z [ix iy iz]``, optional Velocities section ``id vx vy vz
omegax omegay omegaz``) and LAMMPS text dumps (columns ``id``, positions ``x y z`` /
``xu yu zu`` / ``xs ys zs``, ``radius`` or ``diameter``, optional ``type``, ``vx..``,
``omegax..``, ``density`` or ``mass``, ``ix iy iz``), orthorhombic periodic boxes, SI units
(``units si``). One material per distinct (type, density); elastic constants and friction
are given by the caller (LAMMPS data files do not carry them).
"""

from __future__ import annotations

import contextlib
import math
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import h5py
import numpy as np

from openmm_gran.state import planar
from openmm_gran.state.state import ContactModel, Contacts, Materials, State, StateError

if TYPE_CHECKING:  # the annotations only
    from typing import TextIO

EXPORT_FORMATS = ("lammps-dump", "extxyz", "vtu", "lammps-data")
IMPORT_FORMATS = ("lammps-data", "lammps-dump")

# ASE accepts only element symbols as species: placeholder symbol of element k + 1
_SYMBOLS = (
    "H He Li Be B C N O F Ne Na Mg Al Si P S Cl Ar K Ca Sc Ti V Cr Mn Fe Co Ni Cu "
    "Zn Ga Ge As Se Br Kr"
).split()


class ExchangeError(ValueError):
    """A file cannot be exported or imported (the message names the file and the problem)."""


# ======================================================================== frames
@dataclass
class FrameContacts:
    """Contacts of one frame: pairs (Nc, 2) i < j, branch (Nc, 3) m (x_j in the image of
    the contact minus x_i), normal_force (Nc,) N, tangential_force (Nc, 3) N (by i on j),
    overlap (Nc,) m."""

    pairs: np.ndarray
    branch: np.ndarray
    normal_force: np.ndarray
    tangential_force: np.ndarray
    overlap: np.ndarray

    @property
    def normal(self) -> np.ndarray:
        """(Nc, 3) unit branch vectors (from i to j; zero where the branch is zero)."""
        d = np.linalg.norm(self.branch, axis=1)
        return self.branch / np.where(d > 0, d, 1.0)[:, None]

    @property
    def force(self) -> np.ndarray:
        """Total contact force exerted by i on j (N): F_N n + F_T (n from i to j)."""
        return self.normal_force[:, None] * self.normal + self.tangential_force


@dataclass
class Frame:
    """One exported configuration (SI): positions as stored (any image)."""

    time: float
    step: int
    position: np.ndarray
    velocity: np.ndarray
    angular_velocity: np.ndarray
    contacts: FrameContacts | None


def read_frames(
    path: str | Path, frames: str | int = "all"
) -> tuple[State, list[Frame], str | None]:
    """(state, list of Frame, note) for an openmm-gran file.

    ``frames``: "all" (every /trajectory frame when the file has one, else the state),
    "state" (the state stored at the root, ignoring /trajectory) or an int (that
    trajectory frame; negative counts from the end). ``note`` is a sentence about what
    was left out (contacts not stored), or None. The cell of trajectory frames is the
    file's /cell/matrix (``gran run`` holds the cell fixed).
    """
    from openmm_gran.files.state_file import load_state
    from openmm_gran.files.trajectory import n_frames, read_frame

    path = Path(path)
    state = load_state(path)
    from openmm_gran.files.state_file import h5_errors

    with h5_errors(path, "/trajectory"), h5py.File(path, "r") as f:
        has_traj = "trajectory" in f
    if frames == "state" or (frames == "all" and not has_traj):
        return state, [_state_frame(state)], None
    if not has_traj:
        raise ExchangeError(
            f"{path}: no /trajectory, so there is no frame {frames}; "
            "use --frame state (or all) to export the state"
        )
    nf = n_frames(path)
    if frames == "all":
        ks = range(nf)
    else:
        k = int(frames)
        if not -nf <= k < nf:
            raise ExchangeError(f"{path}: frame {k} out of range (the trajectory has {nf} frames)")
        ks = [k % nf]
    out, missing = [], False
    for k in ks:
        fr = read_frame(path, k)
        c = fr.get("contacts")
        fc = None
        if c is not None and "pairs" in c:
            pairs = np.asarray(c["pairs"], np.int64).reshape(-1, 2)
            x = np.asarray(fr["position"], float)
            img = np.asarray(c.get("image", np.zeros((len(pairs), 3))), float)
            branch = x[pairs[:, 1]] + img * _box(state)[1] - x[pairs[:, 0]]
            fc = FrameContacts(
                pairs,
                branch,
                np.asarray(c["normal_force"], float),
                np.asarray(c["tangential_force"], float).reshape(-1, 3),
                np.asarray(c["overlap"], float),
            )
        else:
            missing = True
        out.append(
            Frame(
                fr["time"],
                int(fr.get("step", k)),
                np.asarray(fr["position"]),
                np.asarray(fr["velocity"]),
                np.asarray(fr["angular_velocity"]),
                fc,
            )
        )
    note = (
        (
            f"{path}: /trajectory has no stored contacts (written with --no-contacts): "
            "no contact network exported"
        )
        if missing
        else None
    )
    return state, out, note


def _state_frame(state: State) -> Frame:
    from openmm_gran.analysis import measures

    net = measures.contact_network(state)  # 3D vectors in 2D too (planar embedding)
    fc = FrameContacts(net.pairs, net.branch, net.normal_force, net.tangential_force, net.overlap)
    x, v, w = state.position, state.velocity, state.angular_velocity
    if state.dimension == 2:
        x, v, w = planar.embed_vectors(x), planar.embed_vectors(v), planar.embed_angular(w)
    return Frame(float(state.time), int(state.step), x, v, w, fc)


def _box(state: State):
    """(lower corner (3,), lengths (3,)) of the exported box (m): the cell, and in 2D the
    z extent [-R_max, R_max] of the planar embedding (see module doc)."""
    if state.dimension == 2:
        r = float(np.max(state.radius))
        L = state.lengths
        return np.array([0.0, 0.0, -r]), np.array([L[0], L[1], 2.0 * r])
    return np.zeros(3), state.lengths


def _bounds(state: State):
    """The three box-bound lines ``lo hi`` of the LAMMPS files."""
    lo, L = _box(state)
    return [f"{float(lo[a])!r} {float(lo[a] + L[a])!r}" for a in range(3)]


# ======================================================================== writing
def contacts_path(out: str | Path) -> Path:
    """The contact-network file written beside ``out``: FILE.contacts.SUFFIX."""
    out = Path(out)
    return out.with_name(out.stem + ".contacts" + out.suffix)


def output_paths(out: str | Path, fmt: str, n_frames: int, contacts: bool) -> list[Path]:
    """The files :func:`export` will create for ``out`` (checked before writing)."""
    out = Path(out)
    if fmt == "vtu" and n_frames > 1:
        return [out.with_suffix(".pvd"), out.with_name(out.stem + "_frames")]
    paths = [out]
    if contacts and fmt in ("lammps-dump", "vtu"):
        paths.append(contacts_path(out))
    return paths


def export(
    path: str | Path,
    fmt: str,
    out: str | Path,
    frames: str | int = "all",
    contacts: bool = True,
    overwrite: bool = False,
) -> dict:
    """Export the state (or trajectory) of ``path`` to ``out`` in ``fmt`` (see module doc).

    Returns {"files": [...], "frames": F, "grains": N, "contacts": [Nc per frame] or None,
    "note": str or None}. Nothing is replaced unless ``overwrite``; every file appears
    only once complete.
    """
    from openmm_gran.files.state_file import check_writable

    if fmt not in EXPORT_FORMATS:
        raise ExchangeError(
            f"unknown export format {fmt!r} (choose from {', '.join(EXPORT_FORMATS)})"
        )
    state, frs, note = read_frames(path, frames)
    if fmt == "lammps-data" and len(frs) > 1:
        raise ExchangeError(
            f"{path}: a LAMMPS data file holds one configuration, and "
            f"the trajectory has {len(frs)} frames: choose one with "
            "--frame K (or --frame state)"
        )
    want_contacts = contacts and fmt in ("lammps-dump", "vtu")
    have_contacts = want_contacts and all(f.contacts is not None for f in frs)
    paths = output_paths(out, fmt, len(frs), have_contacts)
    for p in paths:
        if p.suffix == "" and p.name.endswith("_frames"):
            if p.exists() and not overwrite:
                raise FileExistsError(f"{p}: exists; refusing to replace it (pass --overwrite)")
        else:
            check_writable(p, overwrite)
    if fmt == "lammps-dump":
        with _atomic_text(paths[0], overwrite) as fh:
            for fr in frs:
                write_lammps_dump_frame(fh, state, fr)
        if have_contacts:
            with _atomic_text(paths[1], overwrite) as fh:
                for fr in frs:
                    write_lammps_local_frame(fh, state, fr)
    elif fmt == "extxyz":
        with _atomic_text(paths[0], overwrite) as fh:
            for fr in frs:
                write_extxyz_frame(fh, state, fr)
    elif fmt == "lammps-data":
        with _atomic_text(paths[0], overwrite) as fh:
            write_lammps_data(fh, state, frs[0], title=f"{Path(path).name} (openmm-gran)")
    else:
        _export_vtu(state, frs, Path(out), have_contacts, overwrite)
    if want_contacts and not have_contacts and note is None:
        note = "no contact network exported"
    if fmt == "extxyz" and contacts:
        note = (
            "extended XYZ has no bonds: the contact network is not written "
            "(use --format lammps-dump or vtu for force chains)"
        )
    return {
        "files": [str(p) for p in paths],
        "frames": len(frs),
        "grains": state.n,
        "contacts": [len(f.contacts.pairs) for f in frs] if have_contacts else None,
        "note": note,
    }


@contextlib.contextmanager
def _atomic_text(path: Path, overwrite: bool):
    path = Path(path)
    directory = path.parent if str(path.parent) else Path(".")
    fd, tmp = tempfile.mkstemp(dir=directory, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as fh:
            yield fh
        _commit(tmp, path, overwrite)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def _commit(tmp, path: Path, overwrite: bool) -> None:
    from openmm_gran.files.state_file import _commit as commit  # same rule as the state files

    commit(tmp, path, overwrite)


def _wrap(state: State, x: np.ndarray):
    """Positions wrapped into the box [lo, lo + L) and the integer image flags of the
    original ones."""
    lo, L = _box(state)
    img = np.floor((x - lo) / L)
    xw = x - img * L
    xw = np.where(xw >= lo + L, xw - L, xw)  # round-off at the upper face
    return xw, img.astype(np.int64)


def _fmt_rows(fh, columns, fmts) -> None:
    """Write columns (list of 1-D arrays) with per-column printf formats, row-wise."""
    if not len(columns[0]):
        return
    data = np.column_stack([np.asarray(c, dtype=object) for c in columns])
    line = " ".join(fmts) + "\n"
    fh.writelines(line % tuple(row) for row in data)


_R = "%.17g"


def write_lammps_dump_frame(fh: TextIO, state: State, fr: Frame) -> None:
    """One ``ITEM:`` block of a LAMMPS text dump (SI units, see module doc)."""
    n = state.n
    xw, img = _wrap(state, np.asarray(fr.position, float))
    fh.write(
        f"ITEM: TIMESTEP\n{int(fr.step)}\nITEM: TIME\n{fr.time!r}\n"
        f"ITEM: NUMBER OF ATOMS\n{n}\nITEM: BOX BOUNDS pp pp pp\n"
    )
    for b in _bounds(state):
        fh.write(b + "\n")
    fh.write("ITEM: ATOMS id type x y z radius vx vy vz omegax omegay omegaz mass ix iy iz\n")
    v, w = np.asarray(fr.velocity, float), np.asarray(fr.angular_velocity, float)
    cols = [
        np.arange(1, n + 1),
        state.material + 1,
        xw[:, 0],
        xw[:, 1],
        xw[:, 2],
        state.radius,
        v[:, 0],
        v[:, 1],
        v[:, 2],
        w[:, 0],
        w[:, 1],
        w[:, 2],
        state.mass,
        img[:, 0],
        img[:, 1],
        img[:, 2],
    ]
    _fmt_rows(fh, cols, ["%d", "%d"] + [_R] * 11 + ["%d"] * 3)


def write_lammps_local_frame(fh: TextIO, state: State, fr: Frame) -> None:
    """One block of a LAMMPS local dump of the contacts (see module doc)."""
    c = fr.contacts
    nc = len(c.pairs)
    fh.write(
        f"ITEM: TIMESTEP\n{int(fr.step)}\nITEM: TIME\n{fr.time!r}\n"
        f"ITEM: NUMBER OF ENTRIES\n{nc}\nITEM: BOX BOUNDS pp pp pp\n"
    )
    for b in _bounds(state):
        fh.write(b + "\n")
    fh.write("ITEM: ENTRIES id1 id2 fx fy fz fn ftx fty ftz ft overlap\n")
    f = c.force
    ft = c.tangential_force
    cols = [
        c.pairs[:, 0] + 1,
        c.pairs[:, 1] + 1,
        f[:, 0],
        f[:, 1],
        f[:, 2],
        c.normal_force,
        ft[:, 0],
        ft[:, 1],
        ft[:, 2],
        np.linalg.norm(ft, axis=1),
        c.overlap,
    ]
    _fmt_rows(fh, cols, ["%d", "%d"] + [_R] * 9)


def write_lammps_data(fh: TextIO, state: State, fr: Frame, title: str = "openmm-gran") -> None:
    """A LAMMPS data file, atom_style sphere, units si (see module doc)."""
    n = state.n
    xw, img = _wrap(state, np.asarray(fr.position, float))
    ntypes = int(state.material.max()) + 1
    dim = "; 2D: dimension 2, areal density" if state.dimension == 2 else ""
    fh.write(
        f"LAMMPS data file from {title} (units si, atom_style sphere{dim})\n\n"
        f"{n} atoms\n{ntypes} atom types\n\n"
    )
    for b, s in zip(_bounds(state), "xyz"):
        fh.write(f"{b} {s}lo {s}hi\n")
    fh.write("\nAtoms # sphere\n\n")
    cols = [
        np.arange(1, n + 1),
        state.material + 1,
        2.0 * state.radius,
        state.grain_density,
        xw[:, 0],
        xw[:, 1],
        xw[:, 2],
        img[:, 0],
        img[:, 1],
        img[:, 2],
    ]
    _fmt_rows(fh, cols, ["%d", "%d"] + [_R] * 5 + ["%d"] * 3)
    fh.write("\nVelocities\n\n")
    v, w = np.asarray(fr.velocity, float), np.asarray(fr.angular_velocity, float)
    cols = [np.arange(1, n + 1), v[:, 0], v[:, 1], v[:, 2], w[:, 0], w[:, 1], w[:, 2]]
    _fmt_rows(fh, cols, ["%d"] + [_R] * 6)


def write_extxyz_frame(fh: TextIO, state: State, fr: Frame) -> None:
    """One block of an extended XYZ file (see module doc)."""
    n = state.n
    if state.material.max() >= len(_SYMBOLS):
        raise ExchangeError(f"extxyz export supports at most {len(_SYMBOLS)} materials")
    lo, L = _box(state)
    lattice = " ".join(repr(float(v)) for v in np.diag(L).ravel())
    origin = f'Origin="{" ".join(repr(float(v)) for v in lo)}" ' if lo.any() else ""
    pbc = '"T T F"' if state.dimension == 2 else '"T T T"'
    fh.write(f"{n}\n")
    fh.write(
        f'Lattice="{lattice}" {origin}'
        "Properties=species:S:1:pos:R:3:radius:R:1:velocities:R:3:"
        "angular_velocity:R:3:material:I:1 "
        f"pbc={pbc} Time={fr.time!r} Step={int(fr.step)} "
        'units="SI: m, m/s, rad/s, s"\n'
    )
    x = np.asarray(fr.position, float)
    v, w = np.asarray(fr.velocity, float), np.asarray(fr.angular_velocity, float)
    species = np.array(_SYMBOLS, dtype=object)[state.material]
    cols = [
        species,
        x[:, 0],
        x[:, 1],
        x[:, 2],
        state.radius,
        v[:, 0],
        v[:, 1],
        v[:, 2],
        w[:, 0],
        w[:, 1],
        w[:, 2],
        state.material,
    ]
    _fmt_rows(fh, cols, ["%s"] + [_R] * 10 + ["%d"])


def _grain_mesh(state: State, fr: Frame):
    import meshio

    n = state.n
    return meshio.Mesh(
        np.asarray(fr.position, float),
        [("vertex", np.arange(n, dtype=np.int64)[:, None])],
        point_data={
            "radius": state.radius.copy(),
            "velocity": np.asarray(fr.velocity, float),
            "angular_velocity": np.asarray(fr.angular_velocity, float),
            "material": state.material.astype(np.int32),
            "id": np.arange(1, n + 1, dtype=np.int32),
        },
    )


def _contact_mesh(state: State, fr: Frame):
    import meshio

    c = fr.contacts
    nc = len(c.pairs)
    x = np.asarray(fr.position, float)
    a = x[c.pairs[:, 0]]
    pts = np.concatenate([a, a + c.branch]) if nc else np.zeros((0, 3))
    lines = np.stack([np.arange(nc), nc + np.arange(nc)], axis=1).astype(np.int64)
    cd = {
        "normal_force": c.normal_force,
        "tangential_force": c.tangential_force,
        "force": c.force,
        "overlap": c.overlap,
        "id1": (c.pairs[:, 0] + 1).astype(np.int32),
        "id2": (c.pairs[:, 1] + 1).astype(np.int32),
    }
    return meshio.Mesh(pts, [("line", lines)], cell_data={k: [v] for k, v in cd.items()})


def _write_mesh(mesh, path: Path, overwrite: bool) -> None:
    import meshio

    directory = path.parent if str(path.parent) else Path(".")
    fd, tmp = tempfile.mkstemp(dir=directory, prefix=f".{path.stem}.", suffix=".vtu")
    os.close(fd)
    try:
        meshio.write(tmp, mesh, file_format="vtu", binary=True)
        _commit(tmp, path, overwrite)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def _export_vtu(state: State, frs, out: Path, contacts: bool, overwrite: bool) -> None:
    if len(frs) == 1:
        _write_mesh(_grain_mesh(state, frs[0]), out, overwrite)
        if contacts:
            _write_mesh(_contact_mesh(state, frs[0]), contacts_path(out), overwrite)
        return
    import shutil

    base = out.with_suffix("")
    final_dir = base.with_name(base.name + "_frames")
    tmp_dir = Path(
        tempfile.mkdtemp(dir=out.parent if str(out.parent) else ".", prefix=f".{final_dir.name}.")
    )
    try:
        entries = []
        for k, fr in enumerate(frs):
            g = f"grains_{k:06d}.vtu"
            _write_mesh(_grain_mesh(state, fr), tmp_dir / g, False)
            entries.append((fr.time, 0, g))
            if contacts:
                c = f"contacts_{k:06d}.vtu"
                _write_mesh(_contact_mesh(state, fr), tmp_dir / c, False)
                entries.append((fr.time, 1, c))
        rel = final_dir.name
        pvd = [
            '<?xml version="1.0"?>',
            '<VTKFile type="Collection" version="0.1" byte_order="LittleEndian">',
            "  <Collection>",
        ]
        pvd += [
            f'    <DataSet timestep="{t!r}" group="" part="{part}" file="{rel}/{name}"/>'
            for t, part, name in entries
        ]
        pvd += ["  </Collection>", "</VTKFile>", ""]
        if final_dir.exists():
            if not overwrite:
                raise FileExistsError(f"{final_dir}: exists (pass --overwrite)")
            shutil.rmtree(final_dir)
        os.chmod(tmp_dir, 0o777 & ~_umask())
        os.replace(tmp_dir, final_dir)
    except BaseException:
        shutil.rmtree(tmp_dir, ignore_errors=True)
        raise
    with _atomic_text(out.with_suffix(".pvd"), overwrite) as fh:
        fh.write("\n".join(pvd))


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


# ======================================================================== import
@dataclass
class _Atoms:
    ids: np.ndarray
    type: np.ndarray
    radius: np.ndarray
    density: np.ndarray | None
    position: np.ndarray
    velocity: np.ndarray | None
    angular_velocity: np.ndarray | None
    lo: np.ndarray
    hi: np.ndarray
    step: int
    time: float | None


def _import_options(path, dimension, tangential, normal_stiffness):
    """The dimension and tangential law of an import, checked (ExchangeError), with defaults."""
    dimension = int(dimension)
    if dimension not in (2, 3):
        raise ExchangeError(f"--dimension must be 2 or 3, got {dimension}")
    tangential = tangential or ("mindlin" if dimension == 3 else "linear")
    if dimension == 2:
        if normal_stiffness is None or not (np.isfinite(normal_stiffness) and normal_stiffness > 0):
            raise ExchangeError(
                f"{path}: a 2D import needs --normal-stiffness K_N > 0 (N/m):"
                " the linear contact law of disks is not in LAMMPS files "
                f"(got {normal_stiffness})"
            )
        if tangential not in ("linear", "none"):
            raise ExchangeError(f"--tangential {tangential}: disks take 'linear' or 'none'")
    elif tangential not in ("mindlin", "none"):
        raise ExchangeError(f"--tangential {tangential}: spheres take 'mindlin' or 'none'")
    return dimension, tangential


def import_lammps(
    path: str | Path,
    fmt: str,
    *,
    young: float = 70e9,
    poisson: float = 0.3,
    density: float | None = None,
    friction: float = 0.3,
    damping_ratio: float = 0.0,
    tangential: str | None = None,
    frame: int = -1,
    dimension: int = 3,
    normal_stiffness: float | None = None,
) -> State:
    """A State from a LAMMPS data file or text dump (atom_style sphere, units si).

    ``young`` (Pa), ``poisson`` (-): elastic constants of every material; ``density``
    (kg/m^3): overrides the file's density column, and is needed when the file has none
    (a dump without ``density`` or ``mass`` columns); ``friction``, ``damping_ratio``,
    ``tangential`` (default "mindlin"): the contact model; ``frame``: the dump frame
    (negative from the end). Positions are shifted so that the box starts at the origin;
    grains are in id order. Raises ExchangeError naming the file, line and problem.

    ``dimension`` 2: a LAMMPS ``dimension 2`` file (what ``gran export`` writes for disks):
    every atom at the same z, vz = 0, spins about z only; densities are areal (kg/m^2, the
    LAMMPS 2D convention: mass = density pi r^2); the state is a 2D one with the linear law
    of disks, ``normal_stiffness`` K_N (N/m, required: it is not in LAMMPS files),
    ``tangential`` "linear" (default, K_T/K_N of `ContactModel.linear`) or "none";
    ``young`` and ``poisson`` are not used.
    """
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such file")
    dimension, tangential = _import_options(path, dimension, tangential, normal_stiffness)
    if fmt == "lammps-data":
        a = _read_lammps_data(path)
    elif fmt == "lammps-dump":
        a = _read_lammps_dump(path, frame, dimension)
    else:
        raise ExchangeError(
            f"unknown import format {fmt!r} (choose from {', '.join(IMPORT_FORMATS)})"
        )
    if dimension == 2:
        return _disks_state(
            path, fmt, a, density, friction, damping_ratio, tangential, float(normal_stiffness)
        )
    rho = _densities(path, a, density, "kg/m^3")
    materials, material = _materials(a, rho, float(young), float(poisson))
    L = a.hi - a.lo
    n = len(a.ids)
    state = State(
        radius=a.radius,
        position=a.position - a.lo,
        cell=np.diag(L),
        materials=materials,
        velocity=a.velocity if a.velocity is not None else np.zeros((n, 3)),
        angular_velocity=(
            a.angular_velocity if a.angular_velocity is not None else np.zeros((n, 3))
        ),
        material=material,
        contact_model=ContactModel(float(friction), float(damping_ratio), tangential),
        contacts=Contacts(),
        time=float(a.time or 0.0),
        step=int(a.step),
    )
    hint = ""
    if np.ptp(a.position[:, 2]) == 0.0 and L[2] <= 2.0 * float(a.radius.max()):
        hint = " (all atoms at one z in a thin box: a 2D file? give --dimension 2)"
    return _validated(state, path, a, f"--format {fmt}", hint)


def _materials(a: _Atoms, rho, young: float, poisson: float):
    """One material per distinct (type, density): (Materials, material index per atom)."""
    keys = np.stack([a.type.astype(float), rho], axis=1)
    uniq, material = np.unique(keys, axis=0, return_inverse=True)
    m = len(uniq)
    return (
        Materials(np.full(m, young), np.full(m, poisson), uniq[:, 1].copy()),
        np.asarray(material).reshape(-1),
    )


def _validated(state: State, path, a: _Atoms, args: str, hint: str = "") -> State:
    """The imported state with its provenance (source, LAMMPS types and ids), validated."""
    state.extras["source"] = f"gran import {path.name} {args}"
    state.extras["lammps/type"] = a.type.astype(np.int64)
    state.extras["lammps/id"] = a.ids.astype(np.int64)
    try:
        state.validate()
    except StateError as e:
        raise ExchangeError(
            f"{path}: the imported packing is not a valid "
            f"{'2D ' if state.dimension == 2 else ''}state: {e}{hint}"
        ) from None
    return state


def _densities(path, a: _Atoms, density, unit: str) -> np.ndarray:
    if density is not None:
        rho = np.full(len(a.ids), float(density))
    elif a.density is not None:
        rho = a.density
    else:
        raise ExchangeError(f"{path}: no density or mass column; give --density")
    if np.any(~np.isfinite(rho)) or np.any(rho <= 0):
        raise ExchangeError(f"{path}: densities must be > 0 {unit} (got {rho.min()})")
    if np.any(a.radius <= 0):
        k = int(np.argmax(a.radius <= 0))
        raise ExchangeError(
            f"{path}: atom id {a.ids[k]} has diameter 0 (a point particle): not a granular sphere"
        )
    return rho


def _disks_state(
    path, fmt, a: _Atoms, density, friction, damping_ratio, tangential, normal_stiffness
) -> State:
    """The 2D State of a LAMMPS ``dimension 2`` file (import_lammps)."""
    rho = _densities(path, a, density, "kg/m^2 (areal, 2D)")
    L = a.hi - a.lo
    scale = float(max(L[0], L[1]))
    z = a.position[:, 2]
    if np.ptp(z) > 1e-9 * scale:
        raise ExchangeError(
            f"{path}: not a 2D file: the atoms' z spans {np.ptp(z):.3g} m "
            "(LAMMPS dimension 2 puts every atom at one z)"
        )
    n = len(a.ids)
    v = a.velocity if a.velocity is not None else np.zeros((n, 3))
    w = a.angular_velocity if a.angular_velocity is not None else np.zeros((n, 3))
    vmax = float(np.abs(v).max()) if n else 0.0
    if np.any(np.abs(v[:, 2]) > 1e-12 * max(vmax, 1e-300)):
        raise ExchangeError(f"{path}: not a 2D file: some atoms have vz != 0")
    wmax = float(np.abs(w).max()) if n else 0.0
    if np.any(np.abs(w[:, :2]) > 1e-12 * max(wmax, 1e-300)):
        raise ExchangeError(f"{path}: not a 2D file: some atoms spin about x or y")
    materials, material = _materials(a, rho, np.nan, np.nan)
    cm = ContactModel.linear(
        normal_stiffness, float(friction), damping_ratio=float(damping_ratio), tangential=tangential
    )
    state = State(
        radius=a.radius,
        position=(a.position - a.lo)[:, :2],
        cell=np.diag(L[:2]),
        dimension=2,
        materials=materials,
        velocity=v[:, :2].copy(),
        angular_velocity=w[:, 2].copy(),
        material=material,
        contact_model=cm,
        time=float(a.time or 0.0),
        step=int(a.step),
    )
    return _validated(state, path, a, f"--format {fmt} --dimension 2")


#: the section keywords of a LAMMPS data file
_DATA_SECTIONS = (
    "Atoms",
    "Velocities",
    "Masses",
    "Ellipsoids",
    "Lines",
    "Triangles",
    "Bodies",
    "Bonds",
    "Angles",
    "Dihedrals",
    "Impropers",
    "Pair Coeffs",
    "PairIJ Coeffs",
    "Bond Coeffs",
    "Angle Coeffs",
    "Dihedral Coeffs",
    "Improper Coeffs",
)


def _read_lammps_data(path: Path) -> _Atoms:
    with open(path) as fh:
        lines = fh.read().splitlines()
    n_atoms, lo, hi, sections = _data_sections(lines, path)
    if "Atoms" not in sections:
        raise ExchangeError(f"{path}: no Atoms section")
    ids, atoms = _data_atoms(sections["Atoms"], n_atoms, path)
    x = atoms[:, 4:7].copy()
    if atoms.shape[1] == 10:
        x += atoms[:, 7:10] * (hi - lo)
    vel = omega = None
    if "Velocities" in sections:
        _, vstart, vrows = sections["Velocities"]
        v = _table(path, vstart, vrows, (7,), "Velocities (id vx vy vz omegax omegay omegaz)")
        v = v[np.argsort(v[:, 0], kind="stable")]
        if len(v) != len(ids) or np.any(v[:, 0].astype(np.int64) != ids):
            raise ExchangeError(
                f"{path}: the Velocities section does not list the same "
                "atom ids as the Atoms section"
            )
        vel, omega = v[:, 1:4].copy(), v[:, 4:7].copy()
    return _Atoms(
        ids,
        atoms[:, 1].astype(np.int64),
        0.5 * atoms[:, 2],
        atoms[:, 3].copy(),
        x,
        vel,
        omega,
        lo,
        hi,
        0,
        None,
    )


def _data_atoms(section, n_atoms: int, path):
    """The ids and rows of the Atoms section (atom_style sphere), sorted by id."""
    style, start, rows = section
    if style and style.split()[0] != "sphere":
        raise ExchangeError(
            f"{path}:{start}: Atoms section is 'atom_style {style}'; only "
            "atom_style sphere (id type diameter density x y z) is read"
        )
    atoms = _table(path, start, rows, (7, 10), "Atoms (id type diameter density x y z [ix iy iz])")
    if len(atoms) != n_atoms:
        raise ExchangeError(
            f"{path}: header says {n_atoms} atoms, the Atoms section has {len(atoms)} lines"
        )
    order = np.argsort(atoms[:, 0], kind="stable")
    atoms = atoms[order]
    ids = atoms[:, 0].astype(np.int64)
    if len(np.unique(ids)) != len(ids):
        raise ExchangeError(f"{path}: duplicate atom ids in the Atoms section")
    return ids, atoms


def _data_sections(lines, path):
    """The header of a data file (number of atoms, box lo and hi) and its sections, each
    (comment of its keyword line, first line index, lines)."""
    n_atoms = None
    lo, hi = np.zeros(3), np.zeros(3)
    got_box = [False] * 3
    k = 1  # the first line is a title
    sections = {}
    keywords = _DATA_SECTIONS
    while k < len(lines):
        raw = lines[k]
        line = raw.split("#")[0].strip()
        head = raw.strip()
        name = next(
            (
                kw
                for kw in keywords
                if head.startswith(kw) and (len(head) == len(kw) or head[len(kw)] in " #\t")
            ),
            None,
        )
        if name is not None:
            comment = raw.split("#", 1)[1].strip() if "#" in raw else ""
            k += 1
            while k < len(lines) and not lines[k].strip():
                k += 1
            start = k
            while k < len(lines) and lines[k].split("#")[0].strip():
                k += 1
            sections[name] = (comment, start, lines[start:k])
            continue
        if line:
            w = line.split()
            try:
                if len(w) == 2 and w[1] == "atoms":
                    n_atoms = int(w[0])
                elif len(w) == 4 and w[2:] in (["xlo", "xhi"], ["ylo", "yhi"], ["zlo", "zhi"]):
                    a = "xyz".index(w[2][0])
                    lo[a], hi[a] = float(w[0]), float(w[1])
                    got_box[a] = True
                elif len(w) >= 6 and w[3:6] == ["xy", "xz", "yz"]:
                    if any(float(v) != 0 for v in w[:3]):
                        raise ExchangeError(
                            f"{path}:{k + 1}: triclinic box (xy xz yz "
                            "tilt factors): only orthorhombic cells are "
                            "supported"
                        )
            except ExchangeError:
                raise
            except ValueError:
                raise ExchangeError(f"{path}:{k + 1}: cannot read header line {raw!r}") from None
        k += 1
    if n_atoms is None:
        raise ExchangeError(f"{path}: no 'N atoms' header line: not a LAMMPS data file")
    if not all(got_box):
        raise ExchangeError(f"{path}: the header lacks xlo xhi / ylo yhi / zlo zhi")
    return n_atoms, lo, hi, sections


def _table(path, start, rows, ncols, what) -> np.ndarray:
    out = []
    for i, raw in enumerate(rows):
        w = raw.split("#")[0].split()
        if len(w) not in ncols:
            raise ExchangeError(
                f"{path}:{start + i + 1}: expected "
                f"{' or '.join(map(str, ncols))} columns for {what}, got "
                f"{len(w)}"
            )
        try:
            out.append([float(v) for v in w])
        except ValueError:
            raise ExchangeError(f"{path}:{start + i + 1}: not a number in {raw!r}") from None
    return np.array(out, float).reshape(-1, ncols[0] if not out else len(out[0]))


def _read_lammps_dump(path: Path, frame: int, dimension: int = 3) -> _Atoms:
    with open(path) as fh:
        lines = fh.read().splitlines()
    k, end = _dump_frame(lines, path, frame)
    step, time, lo, hi, cols, data = _parse_dump_frame(lines, k, end, path)
    c = {name: data[:, j] for j, name in enumerate(cols)}
    if "id" not in c:
        raise ExchangeError(f"{path}: the dump has no 'id' column")
    order = np.argsort(c["id"], kind="stable")
    c = {name: v[order] for name, v in c.items()}
    x = _dump_positions(c, lo, hi - lo, path)
    radius, rho = _dump_radius_density(c, dimension, path)
    typ = c["type"].astype(np.int64) if "type" in c else np.ones(len(radius), np.int64)
    return _Atoms(
        c["id"].astype(np.int64),
        typ,
        radius,
        rho,
        x,
        _columns(c, ("vx", "vy", "vz")),
        _columns(c, ("omegax", "omegay", "omegaz")),
        lo,
        hi,
        step,
        time,
    )


def _dump_frame(lines, path, frame: int):
    """The first line of frame ``frame`` of a dump and the line after it."""
    blocks = [k for k, line in enumerate(lines) if line.startswith("ITEM: TIMESTEP")]
    if not blocks:
        raise ExchangeError(f"{path}: no 'ITEM: TIMESTEP' line: not a LAMMPS text dump")
    if not -len(blocks) <= frame < len(blocks):
        raise ExchangeError(
            f"{path}: frame {frame} out of range (the dump has {len(blocks)} frames)"
        )
    k = blocks[frame]
    end = blocks[blocks.index(k) + 1] if blocks.index(k) + 1 < len(blocks) else len(lines)
    return k, end


def _parse_dump_frame(lines, k: int, end: int, path):
    """The items of the frame in lines k..end: step, time, box lo and hi, the names of the
    atom columns and their values."""
    step, time, n, lo, hi, cols, data = 0, None, None, None, None, None, None
    i = k
    try:
        while i < end:
            line = lines[i]
            if line.startswith("ITEM: TIMESTEP"):
                step, i = int(lines[i + 1].split()[0]), i + 2
            elif line.startswith("ITEM: TIME"):
                time, i = float(lines[i + 1].split()[0]), i + 2
            elif line.startswith("ITEM: NUMBER OF ATOMS"):
                n, i = int(lines[i + 1].split()[0]), i + 2
            elif line.startswith("ITEM: BOX BOUNDS"):
                lo, hi = _dump_box(lines, i, path)
                i += 4
            elif line.startswith("ITEM: ATOMS"):
                cols, data = _dump_atoms(lines, i, n, k, path)
                i += 1 + n
            else:
                i += 1
    except ExchangeError:
        raise
    except (IndexError, ValueError) as e:
        raise ExchangeError(f"{path}:{i + 1}: malformed dump ({e})") from None
    if cols is None or lo is None:
        raise ExchangeError(f"{path}: frame at line {k + 1} lacks ITEM: ATOMS or BOX BOUNDS")
    return step, time, lo, hi, cols, data


def _dump_box(lines, i: int, path):
    """lo, hi of the ITEM: BOX BOUNDS at line i (orthorhombic and periodic)."""
    flags = lines[i].split()[3:]
    if "xy" in flags:
        raise ExchangeError(f"{path}:{i + 1}: triclinic box: only orthorhombic cells are supported")
    if flags[-3:] != ["pp", "pp", "pp"]:
        raise ExchangeError(
            f"{path}:{i + 1}: box bounds {' '.join(flags)}: a "
            "periodic box (pp pp pp) is needed for a state"
        )
    b = np.array([[float(v) for v in lines[i + 1 + a].split()[:2]] for a in range(3)])
    return b[:, 0], b[:, 1]


def _dump_atoms(lines, i: int, n, k: int, path):
    """The column names and the n rows of the ITEM: ATOMS at line i (frame at line k)."""
    cols = lines[i].split()[2:]
    if n is None:
        raise ExchangeError(f"{path}:{i + 1}: ITEM: ATOMS before NUMBER OF ATOMS")
    rows = lines[i + 1 : i + 1 + n]
    if len(rows) < n:
        raise ExchangeError(
            f"{path}: frame at line {k + 1} is truncated ({len(rows)} of {n} atoms)"
        )
    data = np.loadtxt(rows, ndmin=2)
    if data.shape[1] != len(cols):
        raise ExchangeError(
            f"{path}:{i + 2}: {data.shape[1]} values per row, but {len(cols)} columns are named"
        )
    return cols, data


def _columns(c: dict, names):
    """The columns ``names`` of a dump side by side (None unless all are there)."""
    return np.stack([c[s] for s in names], axis=1) if all(s in c for s in names) else None


def _dump_positions(c: dict, lo, L, path):
    """Unwrapped positions: xu yu zu, else x y z or scaled xs ys zs plus the images."""
    x = _columns(c, ("xu", "yu", "zu"))
    if x is None:
        x = _columns(c, ("x", "y", "z"))
        if x is None:
            xs = _columns(c, ("xs", "ys", "zs"))
            if xs is None:
                raise ExchangeError(f"{path}: no position columns (x y z, xu yu zu or xs ys zs)")
            x = lo + xs * L
        img = _columns(c, ("ix", "iy", "iz"))
        if img is not None:
            x = x + img * L
    return x


def _dump_radius_density(c: dict, dimension: int, path):
    """The radii (radius or diameter column) and densities (density, or mass over volume
    or, in 2D, over area: the LAMMPS convention; None without either)."""
    if "radius" in c:
        radius = c["radius"]
    elif "diameter" in c:
        radius = 0.5 * c["diameter"]
    else:
        raise ExchangeError(
            f"{path}: no 'radius' or 'diameter' column (atom_style sphere dumps need one)"
        )
    if "density" in c:
        rho = c["density"]
    elif "mass" in c:
        rho = c["mass"] / (
            (4.0 / 3.0) * math.pi * radius**3 if dimension == 3 else math.pi * radius**2
        )
        # 12 significant digits: the round-off of mass / volume must not split a material
        rho = np.array([float(f"{v:.12g}") for v in rho])
    else:
        rho = None
    return radius, rho
