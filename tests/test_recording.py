"""rerun recordings (openmm_gran.files.recording): the cell box follows the timeline, a blueprint
and a colour legend are shipped, application ids are valid entry names. The .rrd files are
read back with rerun's own reader (rerun.chunk.RrdReader) and checked by value."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from helpers import data_file

from openmm_gran import Loading, Simulation, load_state
from openmm_gran.cli.gran import main
from openmm_gran.files.recording import Recorder, application_id_name

rc = pytest.importorskip("rerun.chunk")


def entity_rows(path, entity, store=None):
    """Rows of one entity: list of dicts (frame, sim_time in s, Boxes3D sizes, ...);
    static rows have frame None."""
    reader = rc.RrdReader(str(path))
    rows = []
    for ch in reader.store(store=store).stream():
        if ch.entity_path != entity:
            continue
        rb = ch.to_record_batch()
        names = [n for n in rb.schema.names if n not in ("log_time", "rerun.controls.RowId")]
        cols = {}
        for n in names:
            c = rb.column(n)
            if n == "sim_time":  # a duration in ns: read the integers
                c = c.cast("int64")
            cols[n] = c.to_pylist()
        for k in range(rb.num_rows):
            r = {n: cols[n][k] for n in names}
            r.setdefault("frame", None)
            if r.get("sim_time") is not None:
                r["sim_time"] = r["sim_time"] * 1e-9
            rows.append(r)
    return sorted(rows, key=lambda r: -1 if r["frame"] is None else r["frame"])


def box_sizes(rows):
    return np.array([2 * np.asarray(r["Boxes3D:half_sizes"][0]) for r in rows])


def test_cell_box_follows_the_timeline_of_a_compression(tmp_path):
    """Isotropic compression: the cell shrinks; the recording holds one box per frame,
    at that frame's time, with that frame's lengths (no static box hiding them)."""
    state = load_state(data_file("dense_500.h5"))
    sim = Simulation(state, platform="Numba", loading=Loading.isotropic(1e6, 1e-2))
    path = tmp_path / "compress.rrd"
    lengths, times = [], []
    with Recorder(path, cell=state.cell) as rec:
        for _ in range(4):
            rec.log_simulation(sim)
            lengths.append(sim.lengths.copy())
            times.append(sim.time)
            sim.run(200)
    lengths = np.array(lengths)
    assert np.all(np.diff(lengths[:, 0]) < 0)  # the cell does shrink
    rows = entity_rows(path, "/cell")
    assert [r["frame"] for r in rows] == [0, 1, 2, 3]  # one per frame, none static
    # rerun stores boxes in float32
    np.testing.assert_allclose(box_sizes(rows), lengths, rtol=2e-7)
    np.testing.assert_allclose(
        [2 * np.asarray(r["Boxes3D:centers"][0]) for r in rows], lengths, rtol=2e-7
    )
    np.testing.assert_allclose([r["sim_time"] for r in rows], times, atol=1e-9)
    grains = entity_rows(path, "/grains")
    assert [r["frame"] for r in grains] == [0, 1, 2, 3]


def test_gran_run_rrd_logs_the_cell_in_every_frame(tmp_path):
    out, rrd = tmp_path / "run.h5", tmp_path / "run.rrd"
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
                "--rrd",
                str(rrd),
            ]
        )
        == 0
    )
    rows = entity_rows(rrd, "/cell")
    L = load_state(out).lengths
    assert [r["frame"] for r in rows] == [0, 1, 2]
    np.testing.assert_allclose(box_sizes(rows), [L] * 3, rtol=2e-7)


def test_gran_run_rrd_of_disks_draws_them_in_the_plane(tmp_path):
    """A 2D state: `gran run --rrd` draws the disks at z = 0 in a box of the cell's two
    lengths and one largest diameter (recording.drawing_geometry)."""
    from helpers import disks_40

    from openmm_gran.files.state_file import save_state

    st = disks_40()
    inp, out, rrd = tmp_path / "d.h5", tmp_path / "run.h5", tmp_path / "run.rrd"
    save_state(st, inp)
    assert (
        main(
            [
                "run",
                str(inp),
                "--out",
                str(out),
                "--steps",
                "20",
                "--every",
                "10",
                "--rrd",
                str(rrd),
            ]
        )
        == 0
    )
    L = load_state(out).lengths
    rows = entity_rows(rrd, "/cell")
    assert [r["frame"] for r in rows] == [0, 1, 2]
    np.testing.assert_allclose(box_sizes(rows), [[L[0], L[1], 2 * st.radius.max()]] * 3, rtol=2e-7)
    grains = entity_rows(rrd, "/grains")
    x = np.asarray(grains[-1]["Points3D:positions"], float)
    assert x.shape == (len(st.radius), 3) and np.all(x[:, 2] == 0.0)


def test_static_picture_gets_a_static_box(tmp_path):
    path = tmp_path / "still.rrd"
    with Recorder(path, cell=[1e-2, 2e-2, 3e-2]) as rec:
        rec.log_vectors("v", np.zeros((2, 3)), np.ones((2, 3)))
    rows = entity_rows(path, "/cell")
    assert len(rows) == 1 and rows[0]["frame"] is None
    np.testing.assert_allclose(box_sizes(rows), [[1e-2, 2e-2, 3e-2]])


def test_blueprint_legend_and_application_id(tmp_path):
    path = tmp_path / "bp.rrd"
    code = (
        "import numpy as np; from openmm_gran.files.recording import Recorder\n"
        f"with Recorder({str(path)!r}, cell=[1, 1, 1], application_id="
        "'openmm-gran/protocols') as r:\n"
        "    r.log_grains(0.0, np.zeros((1, 3)), 0.1)\n"
        "    r.log_scalars(0.0, pressure=1.0)\n"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert "requires migration" not in res.stderr + res.stdout
    reader = rc.RrdReader(str(path))
    assert [s.application_id for s in reader.recordings()] == ["openmm-gran-protocols"]
    bps = reader.blueprints()
    assert len(bps) == 1
    views = {}
    for ch in reader.store(store=bps[0]).stream():
        rb = ch.to_record_batch()
        if "ViewBlueprint:class_identifier" in rb.schema.names:
            kind = rb.column("ViewBlueprint:class_identifier").to_pylist()[0][0]
            origin = rb.column("ViewBlueprint:space_origin").to_pylist()[0][0]
            views.setdefault(kind, []).append(origin)
    assert views["3D"] == ["/"]
    assert "/scalars/pressure" in views["TimeSeries"]
    assert views["TextDocument"] == ["/legend"]
    legend = entity_rows(path, "/legend")
    assert len(legend) == 1 and legend[0]["frame"] is None
    text = legend[0]["TextDocument:text"][0]
    assert "rattlers" in text and "viridis" in text


@pytest.mark.parametrize(
    "name, expected",
    [
        ("openmm-gran", "openmm-gran"),
        ("openmm-gran/protocols", "openmm-gran-protocols"),
        ("probes moduli", "probes-moduli"),
        ("///", "openmm-gran"),
    ],
)
def test_application_id_names(name, expected):
    assert application_id_name(name) == expected
