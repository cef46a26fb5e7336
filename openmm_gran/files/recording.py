"""Visual recordings with rerun (``.rrd`` files, open them with ``rerun FILE.rrd``).

Entities (world units are metres, time lines ``sim_time`` (duration, s) and ``frame``)::

    grains            Points3D, true radii, coloured by coordination or speed
    contacts/forces   LineStrips3D, one segment per contact, radius and colour ~ force
    scalars/<name>    Scalars (kinetic energy, pressure, z, ...)
    vectors/<name>    Arrows3D (eigenmodes, displacement fields)
    cell              Boxes3D wireframe of the periodic cell, logged on the timeline in
                      every frame (the cell of a loading changes size; a recording without
                      any timeline gets it static)
    walls             Boxes3D, one thin plate per planar wall (a run with walls), on the
                      side of the plane away from the grains, spanning the cell's face
    legend            TextDocument (static, markdown): what the colours mean

    rec = Recorder("run.rrd")
    rec.log_grains(t, x, r, colors_by="speed", velocities=v)
    rec.log_force_network(t, endpoints, fn)
    rec.log_scalars(t, kinetic_energy=ek, pressure=p)
    rec.close()

Every recording carries a blueprint (:func:`blueprint`): a 3D view of grains, force chains
and cell, time-series panels of the scalars, and the colour legend. The application id is
made a valid rerun entry name (letters, digits, ``-`` and ``_``), so that the viewer does not
warn "Application ID requires migration".
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # the annotations only
    from collections.abc import Sequence

    import rerun.blueprint as rrb

    from openmm_gran.engine.simulation import Simulation

# viridis, 9 control points (RGB 0..255)
_VIRIDIS = np.array(
    [
        [68, 1, 84],
        [71, 44, 122],
        [59, 81, 139],
        [44, 113, 142],
        [33, 144, 141],
        [39, 173, 129],
        [92, 200, 99],
        [170, 220, 50],
        [253, 231, 37],
    ],
    float,
)
# discrete colours by number of contacts (0, 1, ..., >= 12); 0-1 contacts grey
_COORD = np.array(
    [
        [150, 150, 150],
        [150, 150, 150],
        [49, 54, 149],
        [69, 117, 180],
        [116, 173, 209],
        [171, 217, 233],
        [224, 243, 248],
        [254, 224, 144],
        [253, 174, 97],
        [244, 109, 67],
        [215, 48, 39],
        [165, 0, 38],
        [103, 0, 13],
    ],
    np.uint8,
)


def colormap(
    values: np.ndarray, vmin: float | None = None, vmax: float | None = None
) -> np.ndarray:
    """Map values to viridis RGB colours (uint8, (n, 3))."""
    v = np.asarray(values, float).reshape(-1)
    if v.size == 0:
        return np.zeros((0, 3), np.uint8)
    finite = np.isfinite(v)
    lo = float(np.min(v[finite])) if vmin is None and finite.any() else (vmin or 0.0)
    hi = float(np.max(v[finite])) if vmax is None and finite.any() else (vmax or 1.0)
    t = np.clip((v - lo) / (hi - lo), 0, 1) if hi > lo else np.zeros_like(v)
    t = np.where(finite, t, 0.0)
    s = t * (len(_VIRIDIS) - 1)
    k = np.minimum(s.astype(int), len(_VIRIDIS) - 2)
    w = (s - k)[:, None]
    return ((1 - w) * _VIRIDIS[k] + w * _VIRIDIS[k + 1]).round().astype(np.uint8)


def coordination_colors(counts: np.ndarray) -> np.ndarray:
    c = np.clip(np.asarray(counts, int).reshape(-1), 0, len(_COORD) - 1)
    return _COORD[c]


LEGEND = """\
### Colours

**Grains** (coloured by coordination): number of contacts of the grain

| contacts | colour |
|---|---|
| 0-1 (rattlers) | grey |
| 2-3 | dark to light blue |
| 4-6 | pale blue, white, pale yellow (6: yellow) |
| 7-9 | orange to red |
| 10 and more | dark red |

(probes: rattlers, removed from the backbone, are grey whatever their contacts.)
Grains coloured by speed or by a value use the **viridis** scale: dark violet = smallest,
yellow = largest.

**Force chains** (contacts/forces): one segment per contact between the centres (periodic
image of the second grain); thickness proportional to the normal force, colour viridis from
0 (violet) to the largest normal force of the frame (yellow).

**Cell**: the periodic box, grey wireframe, at the time of each frame.

Units: metres, seconds (timeline `sim_time`), newtons, pascals.
"""


def application_id_name(name: str) -> str:
    """A valid rerun entry name (letters, digits, '-', '_') from ``name``: other characters
    (e.g. '/') become '-' (rerun 0.46 otherwise warns "Application ID requires migration")."""
    s = re.sub(r"[^A-Za-z0-9_-]+", "-", str(name)).strip("-")
    return s or "openmm-gran"


def blueprint(
    scalars: Sequence[str] = ("kinetic_energy", "pressure", "coordination", "solid_fraction"),
    time_series: bool = True,
) -> rrb.Blueprint:
    """The default layout: 3D view (grains, force chains, cell) beside the colour legend,
    and one time-series panel per scalar below (rerun.blueprint)."""
    import rerun.blueprint as rrb

    view3d = rrb.Spatial3DView(
        name="grains and force chains",
        origin="/",
        contents=["/grains", "/contacts/**", "/cell", "/vectors/**"],
    )
    top = rrb.Horizontal(
        view3d, rrb.TextDocumentView(name="legend", origin="/legend"), column_shares=[4, 1]
    )
    if not time_series:
        return rrb.Blueprint(top, collapse_panels=False)
    panels = [
        rrb.TimeSeriesView(name=name.replace("_", " "), origin=f"/scalars/{name}")
        for name in scalars
    ]
    panels.append(rrb.TimeSeriesView(name="all scalars", origin="/scalars"))
    return rrb.Blueprint(
        rrb.Vertical(top, rrb.Grid(*panels), row_shares=[3, 2]), collapse_panels=False
    )


class Recorder:
    """Write a rerun recording to ``path`` (.rrd). ``cell``: optional (3, 3) cell matrix or
    (3,) lengths (m), drawn as a box in every frame (:meth:`log_cell` updates it).
    ``application_id`` names the recording (made a valid rerun entry name).
    ``blueprint``: the layout sent with the recording (default :func:`blueprint`; None:
    none)."""

    def __init__(
        self,
        path: str | Path,
        cell: np.ndarray | None = None,
        application_id: str = "openmm-gran",
        overwrite: bool = False,
        blueprint: rrb.Blueprint | str | None = "default",
    ):
        import rerun as rr

        self._rr = rr
        self.path = Path(path)
        if self.path.exists() and not overwrite:
            raise FileExistsError(
                f"{self.path}: file exists; refusing to replace it (pass --overwrite)"
            )
        self.rec = rr.RecordingStream(application_id_name(application_id))
        self.rec.save(str(self.path))
        self._frame = -1
        self._last_time = None
        self._closed = False
        self._cell = None  # lengths (3,) drawn in every frame
        self._cell_key = None
        self._cell_written = None  # (frame, lengths) last logged
        if blueprint == "default":
            blueprint = globals()["blueprint"]()
        if blueprint is not None:
            self.rec.send_blueprint(blueprint)
        self.rec.log("legend", rr.TextDocument(LEGEND, media_type="text/markdown"), static=True)
        if cell is not None:
            self.log_cell(cell)

    # ------------------------------------------------------------------ helpers
    def _at(self, time) -> None:
        if time is None:
            return
        time = float(time)
        if self._last_time is None or time != self._last_time:
            self._frame += 1
            self._last_time = time
        self.rec.set_time("frame", sequence=self._frame)
        self.rec.set_time("sim_time", duration=time)
        if self._cell is not None and self._cell_written != (self._frame, self._cell_key):
            self._write_cell()

    def _write_cell(self, static: bool = False) -> None:
        self.rec.log(
            "cell",
            self._rr.Boxes3D(mins=[[0.0, 0.0, 0.0]], sizes=[self._cell], colors=[[200, 200, 200]]),
            static=static,
        )
        self._cell_written = (self._frame, self._cell_key)

    def log_cell(self, cell: np.ndarray, time: float | None = None) -> None:
        """The periodic cell ((3, 3) matrix or (3,) lengths, m; a 2D cell, (2, 2) or (2,),
        is drawn flat in the plane z = 0) from now on: logged at ``time`` (s), or at the
        current frame, and again in every later frame until changed. Before the first frame
        it waits for it (it is logged static only if the recording never gets a timeline,
        e.g. a single static picture)."""
        c = np.asarray(cell, float)
        c = np.diag(c) if c.ndim == 2 and c.shape[0] == c.shape[1] else c.reshape(-1)
        if c.shape == (2,):
            c = np.array([c[0], c[1], 0.0])
        if c.shape != (3,):
            raise ValueError(f"cell: (3, 3), (3,), (2, 2) or (2,) expected, got {np.shape(cell)}")
        self._cell = c.copy()
        self._cell_key = tuple(self._cell.tolist())
        if time is not None:
            self._at(time)  # a new frame logs the cell by itself
        if self._frame >= 0 and self._cell_written != (self._frame, self._cell_key):
            self._write_cell()

    # ------------------------------------------------------------------ logging
    def log_grains(
        self,
        time: float,
        positions: np.ndarray,
        radii: np.ndarray | float,
        colors_by: str | None = None,
        *,
        coordination: np.ndarray | None = None,
        velocities: np.ndarray | None = None,
        values: np.ndarray | None = None,
        lengths: np.ndarray | None = None,
        wrap: bool = True,
    ) -> None:
        """Grains as spheres of their true radii at ``time`` (s): ``positions`` (N, 3) and
        ``radii`` in m, ``velocities`` (N, 3) in m/s, ``lengths`` of the cell in m.

        colors_by: None (uniform), "coordination" (number of contacts per grain: pass
        ``coordination`` or ``lengths`` to compute it from overlaps), "speed" (|v|, pass
        ``velocities``), or "values" (any per-grain scalar in ``values``, viridis).
        With ``lengths`` and ``wrap`` the positions are wrapped into the cell.
        """
        x = np.asarray(positions, float).reshape(-1, 3)
        r = np.broadcast_to(np.asarray(radii, float), (len(x),))
        if lengths is not None:
            lengths = np.asarray(lengths, float)
            lengths = np.diag(lengths) if lengths.shape == (3, 3) else lengths.reshape(3)
        colors = None
        if colors_by == "coordination":
            if coordination is None:
                if lengths is None:
                    raise ValueError("colors_by='coordination' needs coordination= or lengths=")
                from openmm_gran.engine.neighbors import find_pairs

                i, j, _, _ = find_pairs(x, r, lengths, 0.0)
                coordination = np.bincount(np.concatenate([i, j]), minlength=len(x))
            colors = coordination_colors(coordination)
        elif colors_by == "speed":
            if velocities is None:
                raise ValueError("colors_by='speed' needs velocities=")
            colors = colormap(np.linalg.norm(np.asarray(velocities, float), axis=1))
        elif colors_by == "values":
            colors = colormap(values)
        elif colors_by is not None:
            raise ValueError(
                f"colors_by must be None, 'coordination', 'speed' or 'values', got {colors_by!r}"
            )
        if lengths is not None and wrap:
            x = x - np.floor(x / lengths) * lengths
        self._at(time)
        self.rec.log("grains", self._rr.Points3D(x, radii=r.astype(np.float32), colors=colors))

    def log_force_network(
        self,
        time: float,
        endpoints: np.ndarray,
        normal_force: np.ndarray,
        max_radius: float | None = None,
        min_fraction: float = 0.0,
    ) -> None:
        """Force chains at ``time`` (s): one segment per contact from ``endpoints`` (Nc, 2, 3)
        (m; centre of i, centre of j in its periodic image), radius proportional to the
        ``normal_force`` (Nc,) (N) (``max_radius``, m, for the largest; default 15% of the median
        segment length) and colour by force. Contacts under ``min_fraction`` of the largest force
        are skipped."""
        seg = np.asarray(endpoints, float).reshape(-1, 2, 3)
        f = np.asarray(normal_force, float).reshape(-1)
        if len(f) != len(seg):
            raise ValueError(f"{len(seg)} segments but {len(f)} forces")
        self._at(time)
        fmax = float(np.max(f)) if len(f) else 0.0
        if fmax <= 0:
            self.rec.log("contacts/forces", self._rr.LineStrips3D(np.zeros((0, 2, 3))))
            return
        keep = f >= min_fraction * fmax
        seg, f = seg[keep], f[keep]
        if max_radius is None:
            max_radius = 0.15 * float(np.median(np.linalg.norm(seg[:, 1] - seg[:, 0], axis=1)))
        radii = (max_radius * np.maximum(f, 0.0) / fmax).astype(np.float32)
        self.rec.log(
            "contacts/forces",
            self._rr.LineStrips3D(seg, radii=radii, colors=colormap(f, 0.0, fmax)),
        )

    def log_scalars(self, time: float, **values: float | None) -> None:
        """Time series at ``time`` (s): ``log_scalars(t, kinetic_energy=..., pressure=...,
        z=...)``; the values are logged as given (the project passes them in SI: J, Pa or
        N/m for disks, - for z)."""
        self._at(time)
        for name, v in values.items():
            if v is None:
                continue
            self.rec.log(f"scalars/{name}", self._rr.Scalars(float(v)))

    def log_vectors(
        self,
        name: str,
        origins: np.ndarray,
        vectors: np.ndarray,
        time: float | None = None,
        scale: float = 1.0,
        colors: np.ndarray | None = None,
    ) -> None:
        """Arrows from ``origins`` (n, 3) (m) along ``vectors`` * ``scale`` (drawn in m: the
        scale turns the vectors' unit into metres); at ``time`` (s), static if None."""
        o = np.asarray(origins, float).reshape(-1, 3)
        v = np.asarray(vectors, float).reshape(-1, 3) * scale
        if colors is None:
            colors = colormap(np.linalg.norm(v, axis=1))
        arrows = self._rr.Arrows3D(origins=o, vectors=v, colors=colors)
        if time is None:
            self.rec.log(f"vectors/{name}", arrows, static=True)
        else:
            self._at(time)
            self.rec.log(f"vectors/{name}", arrows)

    def log_simulation(self, sim: Simulation) -> None:
        """Log the current frame of an engine Simulation: grains coloured by coordination
        (wrapped into the cell), the force network (segment radius growing with the normal
        force), and the time series kinetic energy, pressure, coordination, solid fraction."""
        t = sim.time
        x, lengths = drawing_geometry(sim)
        radius = sim.static.radius
        n = len(radius)
        contacts = sim.contacts()
        counts = (
            np.bincount(contacts.pairs.ravel(), minlength=n) if len(contacts) else np.zeros(n, int)
        )
        self.log_cell(lengths, time=t)
        periodic = np.asarray(getattr(sim, "periodic", np.ones(3, bool)), bool)
        self.log_grains(
            t,
            x,
            radius,
            colors_by="coordination",
            coordination=counts,
            lengths=lengths,
            wrap=bool(periodic.all()),
        )
        ws = getattr(sim.static, "walls", None)
        if ws is not None and len(ws.axis):
            self.log_walls(t, ws.axis, sim.wall_positions(), ws.side, lengths)
        if len(contacts):
            xw = x - np.where(periodic, np.floor(x / lengths), 0.0) * lengths
            ends = force_network_endpoints(xw, contacts.pairs, contacts.branch)
            self.log_force_network(t, ends, contacts.normal_force)
        phi = sim.state_solid_fraction()
        self.log_scalars(
            t,
            kinetic_energy=sim.kinetic_energy(),
            pressure=sim.pressure(),
            coordination=2.0 * len(contacts) / n,
            solid_fraction=phi,
        )

    def log_walls(
        self,
        time: float,
        axis: np.ndarray,
        position: np.ndarray,
        side: np.ndarray,
        lengths: np.ndarray,
    ) -> None:
        """Planar walls (docs/FORMATS.md "Gravity and walls") at ``time`` (s): the plane
        x[axis] = position (m; ``lengths`` of the cell in m) drawn as a plate of thickness 2 % of
        the cell length along its axis, behind the plane (on the side away from the grains, ``side``
        +1: below), as wide as the cell's face; brown, on the timeline (walls move)."""
        L = np.asarray(lengths, float).reshape(3)
        mins, sizes = [], []
        for a, p, sd in zip(
            np.asarray(axis, int), np.asarray(position, float), np.asarray(side, float)
        ):
            lo, size = np.zeros(3), L.copy()
            size[a] = 0.02 * L[a]
            lo[a] = p - size[a] if sd > 0 else p
            mins.append(lo)
            sizes.append(size)
        self._at(time)
        self.rec.log(
            "walls",
            self._rr.Boxes3D(
                mins=np.array(mins).reshape(-1, 3),
                sizes=np.array(sizes).reshape(-1, 3),
                colors=[[150, 100, 60]] * len(mins),
            ),
        )

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        if self._frame < 0 and self._cell is not None:
            self._write_cell(static=True)  # a recording without timeline
        self.rec.flush()
        self.rec.disconnect()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def drawing_geometry(sim: Simulation) -> tuple[np.ndarray, np.ndarray]:
    """(positions (N, 3), cell lengths (3,)) to draw: a 2D run's disks at z = 0 in a slab
    one largest diameter thick (the engine's embedding thickness is not drawn)."""
    x = np.asarray(sim.positions(), float)
    lengths = np.asarray(sim.lengths, float)
    if x.shape[1] == 2:
        from openmm_gran.state.planar import embed_vectors

        x = embed_vectors(x)
        lengths = np.array([lengths[0], lengths[1], 2.0 * float(np.max(sim.static.radius))])
    return x, lengths


def force_network_endpoints(
    position: np.ndarray, pairs: np.ndarray, branch: np.ndarray
) -> np.ndarray:
    """Segments (Nc, 2, 3) from x_i to x_i + r_ij for contacts with branch vectors."""
    x = np.asarray(position, float)
    p = np.asarray(pairs, np.int64).reshape(-1, 2)
    a = x[p[:, 0]]
    return np.stack([a, a + np.asarray(branch, float).reshape(-1, 3)], axis=1)
