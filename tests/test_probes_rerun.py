"""rerun output of the probe commands (--rrd): the recordings are read back with
rerun.chunk.RrdReader and their entities and values checked against the JSON results."""

import json
import subprocess
import sys

import numpy as np
from helpers import rrd_reader, shared_data

from probes._load import load_state
from probes.network import contact_network

DENSE = shared_data("dense_500.h5")


def rrd_columns(path) -> dict:
    """entity path -> {column name: list of values} (log_time and row ids left out)."""
    out = {}
    for ch in rrd_reader()(str(path)).store().stream():
        rb = ch.to_record_batch()
        d = out.setdefault(ch.entity_path, {})
        for name in rb.schema.names:
            if name in ("log_time", "rerun.controls.RowId"):
                continue
            d.setdefault(name, []).extend(rb.column(name).to_pylist())
    return out


def _run(*args):
    r = subprocess.run(
        [sys.executable, "-m", *map(str, args)], capture_output=True, text=True, timeout=120
    )
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout)


def test_moduli_rrd_force_network(tmp_path):
    rrd = tmp_path / "m.rrd"
    out = _run("probes.moduli", DENSE, "--json", "--rrd", rrd)
    assert out["rrd"] == str(rrd)
    cols = rrd_columns(rrd)
    for e in ("/grains", "/contacts/forces", "/cell", "/scalars/bulk_modulus", "/scalars/pressure"):
        assert e in cols, e
    net = contact_network(load_state(DENSE))
    strips = cols["/contacts/forces"]["LineStrips3D:strips"][0]
    radii = np.array(cols["/contacts/forces"]["LineStrips3D:radii"][0])
    assert len(strips) == net.active.sum()  # one chain per contact
    fn = np.sort(net.fn[net.active])
    np.testing.assert_allclose(np.sort(radii) / radii.max(), fn / fn.max(), rtol=1e-5)
    seg = np.array(strips)
    np.testing.assert_allclose(
        np.sort(np.linalg.norm(seg[:, 1] - seg[:, 0], axis=1)),
        np.sort(np.linalg.norm(net.branch[net.active], axis=1)),
        rtol=1e-6,
    )
    assert len(cols["/grains"]["Points3D:positions"][0]) == net.n
    assert np.isclose(cols["/scalars/bulk_modulus"]["Scalars:scalars"][0][0], out["bulk_modulus"])
    r = subprocess.run(
        [sys.executable, "-m", "probes.moduli", DENSE, "--rrd", str(rrd)],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 2 and "exists" in r.stderr


def test_indeterminacy_rrd_one_frame_per_state(tmp_path):
    rrd = tmp_path / "i.rrd"
    out = _run("probes.indeterminacy", DENSE, DENSE, "--json", "--rrd", rrd)
    cols = rrd_columns(rrd)
    assert cols["/grains"]["frame"] == [0, 1]
    assert [x[0] for x in cols["/scalars/h"]["Scalars:scalars"]] == [
        float(s["h"]) for s in out["states"]
    ]


def test_static_stress_probe_rrd(tmp_path):
    rrd = tmp_path / "s.rrd"
    out = _run("probes.stress_probes", DENSE, "--json", "--directions", "8", "--rrd", rrd)
    cols = rrd_columns(rrd)
    w2 = np.array([r["normalized_second_order_work"] for r in out["probes"]])
    ang = np.array([r["strain_direction_deg"] for r in out["probes"]])
    np.testing.assert_allclose(
        [x[0] for x in cols["/probes/static/w2"]["Scalars:scalars"]], w2, rtol=1e-12
    )
    dia = np.array(cols["/probes/static/w2_diagram"]["LineStrips2D:strips"][0][0])
    o = np.argsort(ang)
    # polar diagram: radius 1 + W2n at the strain direction
    np.testing.assert_allclose(np.linalg.norm(dia[:-1], axis=1), 1 + w2[o], rtol=1e-6)
    np.testing.assert_allclose(
        np.degrees(np.arctan2(dia[:-1, 1], dia[:-1, 0])) % 360, ang[o], atol=1e-3
    )
    env = np.array(cols["/probes/static/strain_envelope"]["LineStrips2D:strips"][0][0])
    pl = np.array([r["strain_plane"] for r in out["probes"]])[:, ::-1]
    np.testing.assert_allclose(env[:-1], pl / np.linalg.norm(pl, axis=1).max(), rtol=1e-5)


def test_fluctuation_rrd(tmp_path):
    from probes.fluctuation import w2

    rrd = tmp_path / "f.rrd"
    out = _run("probes.fluctuation", "--json", "--rrd", rrd)
    cols = rrd_columns(rrd)
    n = len(out["path"])
    assert len(cols["/fluctuation/w2_diagram"]["LineStrips2D:strips"]) == n
    k = [x[0] for x in cols["/fluctuation/k"]["Scalars:scalars"]]
    np.testing.assert_allclose(k, [s["k"] for s in out["path"]], rtol=1e-6)
    # the diagram of the last state: radius 1 + W2/max|W2| over 0..360 degrees
    dia = np.array(cols["/fluctuation/w2_diagram"]["LineStrips2D:strips"][-1][0])
    eta = np.array(out["path"][-1]["eta"])
    w = w2(eta, np.linspace(0, 360, len(dia)))
    np.testing.assert_allclose(
        np.linalg.norm(dia, axis=1), 1 + w / np.abs(w).max(), rtol=1e-5, atol=1e-6
    )
