"""End to end through Simulation: the OpenMM custom-force path (Reference, CPU) and the
Numba path give the same run — servo-controlled cell, neighbour-list rebuilds, friction
switched on mid-run."""

import os

import numpy as np
import pytest
from helpers import numba_and_openmm_agree

from openmm_gran.engine.cell import Loading
from openmm_gran.engine.simulation import Simulation
from openmm_gran.state.packing import granular_gas
from openmm_gran.state.state import ContactModel


def small_dense_state():
    gas = granular_gas(24, 0.3, seed=4, contact_model=ContactModel(0.0, 0.3))
    sim = Simulation(gas, platform="Numba", loading=Loading.isotropic(1e5, 3e-2))
    sim.run_until(lambda s: len(s.contacts()) > 30, max_steps=400_000, check_every=2000)
    st = sim.state()
    rng = np.random.default_rng(0)
    st.velocity = rng.normal(scale=0.05, size=(st.n, 3))
    st.angular_velocity = rng.normal(scale=50.0, size=(st.n, 3))
    return st


#: extra OpenMM platforms to check (e.g. OPENMM_GRAN_TEST_PLATFORMS=CUDA on a GPU machine)
EXTRA = [p for p in os.environ.get("OPENMM_GRAN_TEST_PLATFORMS", "").split(",") if p]


#: CPU is marked slow: each rebuild of this run (skin 1e-6) makes a new OpenMM Context, about
#: 5 s on the 2-core machine, and CPU = Reference is checked on its own by
#: test_openmm_backend.py::test_reference_and_cpu_agree
@pytest.mark.parametrize(
    "platform", ["Reference", pytest.param("CPU", marks=pytest.mark.slow)] + EXTRA
)
def test_openmm_and_numba_runs_agree(platform):
    st = small_dense_state()
    ld = Loading.mixed([("stress", 1e5), ("strain_rate", 2.0), ("strain_rate", -1.0)])
    runs = numba_and_openmm_agree(st, ld, platform, skin=1e-6)
    a, b = runs["Numba"], runs[platform]
    np.testing.assert_allclose(b.stress(), a.stress(), rtol=0, atol=1e-8 * np.abs(a.stress()).max())


@pytest.mark.slow
def test_opencl_runs_the_same_simulation():
    """OpenMM's GPU-style kernels (OpenCL; on a CPU through PoCL) run the whole Simulation.
    PoCL keeps positions in float32 even with Precision=double, so agreement is at that
    level. Slow (kernel compilation at every rebuild); run with `pytest -m slow`."""
    import openmm

    names = [
        openmm.Platform.getPlatform(k).getName() for k in range(openmm.Platform.getNumPlatforms())
    ]
    if "OpenCL" not in names:
        pytest.skip("no OpenCL platform")
    st = small_dense_state()
    ld = Loading.mixed([("stress", 1e5), ("strain_rate", 2.0), ("strain_rate", -1.0)])
    runs = {}
    for plat in ("Numba", "OpenCL"):
        sim = Simulation(st, platform=plat, loading=ld, chunk=25, skin=1e-5)
        sim.run(150)
        sim.set_friction(0.3)
        sim.run(150)
        runs[plat] = sim
    a, b = runs["Numba"], runs["OpenCL"]
    tol = 1e-12 if b.backend.precision == "double" and "pocl" not in _opencl_vendor() else 1e-4
    scale = np.abs(a.positions()).max()
    np.testing.assert_allclose(b.positions(), a.positions(), rtol=0, atol=tol * scale)
    np.testing.assert_allclose(
        b.stress(), a.stress(), rtol=0, atol=max(tol, 3e-2) * np.abs(a.stress()).max()
    )


def _opencl_vendor() -> str:
    try:
        import subprocess

        return subprocess.run(["clinfo"], capture_output=True, text=True).stdout.lower()
    except OSError:
        return "pocl"
