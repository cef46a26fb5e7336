"""Small states shared by the tests (glass beads, SI units)."""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np

from openmm_gran.state.state import ContactModel, Materials, State

DATA = Path(__file__).resolve().parents[1] / "data"  # the repository's data/ folder
R = 5e-4  # radius of the test beads (m)


def shared_data(name: str) -> str:
    """Path of a state of the repository's data/ folder (an error if it is missing)."""
    return str(data_file(name))


def data_file(name: str) -> Path:
    """Path of a state of the repository's data/ folder; missing data is an error, not a skip."""
    path = DATA / name
    if not path.exists():
        raise FileNotFoundError(
            f"test state {name} missing from {DATA}: the repository is incomplete"
        )
    return path


def rrd_reader():
    """rerun.chunk.RrdReader, which the tests use to read recordings back. rerun-sdk is a
    dependency of the project; a version without the reader fails the tests that need it
    (a recording that cannot be read back is not checked), it does not skip them."""
    try:
        from rerun.chunk import RrdReader
    except ImportError as exc:
        import pytest

        try:
            import rerun

            version = getattr(rerun, "__version__", "unknown")
        except ImportError:
            version = "not installed"
        pytest.fail(
            f"reading .rrd recordings back needs rerun-sdk with rerun.chunk.RrdReader "
            f"(installed: {version}; tested with 0.46): {exc}",
            pytrace=False,
        )
    return RrdReader


def load_h5(path) -> State:
    """Minimal reader for the benchmark states (independent of openmm_gran.files.state_file)."""
    with h5py.File(path, "r") as f:
        cm = f["contact_model"].attrs
        return State(
            radius=f["grains/radius"][()],
            position=f["grains/position"][()],
            cell=f["cell/matrix"][()],
            materials=Materials(
                f["materials/young_modulus"][()],
                f["materials/poisson_ratio"][()],
                f["materials/density"][()],
            ),
            contact_model=ContactModel(
                float(cm["friction"]), float(cm["damping_ratio"]), str(cm["tangential"])
            ),
        )


def dense_500(friction=0.3, damping=0.5, tangential="mindlin") -> State:
    s = load_h5(data_file("dense_500.h5"))
    s.contact_model = ContactModel(friction, damping, tangential)
    return s


def pair_state(
    gap_x: float,
    v_rel=(0.0, 0.0, 0.0),
    friction=0.3,
    damping=0.0,
    box=20 * R,
    density=2500.0,
    tangential="mindlin",
) -> State:
    """Two equal beads on the x axis in a large periodic cube, centre distance
    2R + gap_x (negative gap = overlap), grain 1 moving at v_rel relative to grain 0
    (velocities split symmetrically)."""
    c = box / 2
    x = np.array([[c - R - gap_x / 2, c, c], [c + R + gap_x / 2, c, c]])
    v = np.array([-0.5 * np.asarray(v_rel), 0.5 * np.asarray(v_rel)])
    mats = Materials(np.array([70e9]), np.array([0.3]), np.array([density]))
    return State(
        radius=np.array([R, R]),
        position=x,
        cell=np.diag([box] * 3),
        materials=mats,
        velocity=v,
        contact_model=ContactModel(friction, damping, tangential),
    )


def random_rotation(seed=0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q *= np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] *= -1
    return q


def numba_and_openmm_agree(state, loading, platform: str, skin: float, spins: bool = False) -> dict:
    """Run ``state`` under ``loading`` on Numba and on the OpenMM ``platform``: 150 steps
    frictionless, then friction 0.3 switched on mid-run (the Context updated in place), 150
    more, chunks of 25 steps; assert both rebuilt their list, some contacts slide, and the
    two runs agree (positions to 1e-12 of the cell, velocities, and with ``spins`` the
    angular velocities, to 1e-9, cell lengths to 1e-13). Returns the two Simulations."""
    from openmm_gran.engine.simulation import Simulation

    runs = {}
    for plat in ("Numba", platform):
        sim = Simulation(state, platform=plat, loading=loading, chunk=25, skin=skin)
        sim.run(150)
        sim.set_friction(0.3)
        sim.run(150)
        runs[plat] = sim
    a, b = runs["Numba"], runs[platform]
    assert a.rebuilds >= 1 and b.rebuilds >= 1
    assert a.contacts().sliding.any()
    scale = np.abs(a.positions()).max()
    np.testing.assert_allclose(b.positions(), a.positions(), rtol=0, atol=1e-12 * scale)
    np.testing.assert_allclose(
        b.velocities(), a.velocities(), rtol=0, atol=1e-9 * np.abs(a.velocities()).max()
    )
    if spins:
        np.testing.assert_allclose(
            b.angular_velocities(),
            a.angular_velocities(),
            rtol=0,
            atol=1e-9 * np.abs(a.angular_velocities()).max(),
        )
    np.testing.assert_allclose(b.lengths, a.lengths, rtol=1e-13)
    return {"Numba": a, platform: b}


def disks_40(friction=0.3):
    """40 frictional disks (radii in [R, 13R/7]) relaxed at kappa = K_N/P ~ 1e4 with the
    linear law (test_probes_2d.packing_at_kappa: in equilibrium with F_T = 0)."""
    from test_probes_2d import KN, packing_at_kappa

    from openmm_gran.state.state import ContactModel, Materials, State

    pos, radius, L, pairs, img, P = packing_at_kappa()
    return State(
        radius=radius,
        position=pos,
        cell=np.diag(L),
        dimension=2,
        materials=Materials.disks(),
        contact_model=ContactModel.linear(KN, friction=friction),
    )


def repo_env() -> dict:
    """The environment of a subprocess that imports this checkout (PYTHONPATH first), one
    engine thread unless the caller's environment says otherwise."""
    import os

    env = dict(os.environ)
    repo = str(Path(__file__).resolve().parent.parent)
    env["PYTHONPATH"] = repo + os.pathsep + env.get("PYTHONPATH", "")
    env.setdefault("OPENMM_GRAN_THREADS", "1")
    env.setdefault("NUMBA_NUM_THREADS", "1")
    return env
