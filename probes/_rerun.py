"""rerun recordings of the probes (``--rrd`` of the commands), written with
:class:`openmm_gran.files.recording.Recorder` (same file conventions; an existing file is refused
unless ``overwrite``).

Entity paths:

    grains, contacts/forces, cell      the contact network with its force chains
                                       (:func:`record_network`; one frame per state,
                                       timeline ``frame``; the cell of each state in
                                       its frame)
    legend                             what the colours mean (openmm_gran.files.recording)
    scalars/<name>                     per-state numbers (pressure, moduli, z*, ...)
    probes/<campaign>/strain_envelope  LineStrips2D: the closed response envelope, strain
                                       increments in the Rendulic plane (x: lateral
                                       (de_l1 + de_l2)/sqrt 2, y: axial), divided by the
                                       campaign's largest |strain| (``scale`` in the label)
    probes/<campaign>/stress_directions  LineStrips2D: unit stress increments (same axes)
    probes/<campaign>/w2_diagram       LineStrips2D: circular diagram of the normalised
                                       second-order work against the strain direction
                                       ([LaRagione2024] Fig. 6): radius 1 + W2n at the strain
                                       direction angle, so W2n = 0 is the unit circle
    probes/<campaign>/w2_zero          LineStrips2D: that unit circle
    probes/<campaign>/w2, .../plastic_fraction, .../strain_direction_deg
                                       Scalars series on the sequence timeline ``probe``
                                       (direction index)
    fluctuation/w2_diagram, fluctuation/w2_zero
                                       the same circular diagram for the model of [LaRagione2024] at
                                       each state of the path (timeline ``path_state``;
                                       W2 divided by its largest |value| at that state)
    fluctuation/k, fluctuation/discriminant, fluctuation/min_w2_forward,
    fluctuation/gamma_over_theta0      Scalars series along the path

``<campaign>`` is ``static`` or ``dynamic_a<i>`` (amplitude index i, the amplitude is
logged under ``probes/<campaign>/relative_amplitude``).
"""

from __future__ import annotations

import numpy as np


def _circle(n: int = 181) -> np.ndarray:
    t = np.linspace(0, 2 * np.pi, n)
    return np.stack([np.cos(t), np.sin(t)], axis=1)


def _polar(angle_deg, radius) -> np.ndarray:
    a = np.radians(np.asarray(angle_deg, float))
    r = np.asarray(radius, float)
    return np.stack([r * np.cos(a), r * np.sin(a)], axis=1)


def _plane_xy(points) -> np.ndarray:
    """(axial, lateral) Rendulic-plane pairs -> (x = lateral, y = axial)."""
    p = np.asarray(points, float).reshape(-1, 2)
    return p[:, ::-1]


def record_network(
    path, nets, labels=None, overwrite: bool = False, scalars=None, application_id: str = "probes"
) -> None:
    """Grains (coloured by backbone coordination, rattlers grey) and the force chains of the
    backbone contacts (segment radius ~ F_N) of each network in ``nets``, one frame each;
    ``scalars``: optional list (one dict per network) logged as scalars/<name>."""
    from openmm_gran.files.recording import Recorder

    nets = list(nets)
    with Recorder(
        path, cell=nets[0].lengths, application_id=application_id, overwrite=overwrite
    ) as rec:
        for k, net in enumerate(nets):
            rec.log_cell(net.lengths, time=float(k))
            x = np.mod(net.position, net.lengths)
            counts = net.coordination_counts(net.active)
            counts = np.where(net.rattler, 0, counts)
            rec.log_grains(float(k), x, net.radius, colors_by="coordination", coordination=counts)
            a = np.flatnonzero(net.active)
            ends = np.stack([x[net.i[a]], x[net.i[a]] + net.branch[a]], axis=1)
            rec.log_force_network(float(k), ends, net.fn[a])
            vals = dict(pressure=net.pressure(), backbone_contacts=float(len(a)))
            if scalars is not None and scalars[k]:
                vals.update(scalars[k])
            rec.log_scalars(
                float(k), **{n: v for n, v in vals.items() if np.isscalar(v) and np.isfinite(v)}
            )
            if labels is not None:
                rec.rec.log("label", rec._rr.TextDocument(str(labels[k])))


def _log_campaign(rec, name: str, rows, amplitude=None) -> None:
    rr = rec._rr
    r = rec.rec
    base = f"probes/{name}"
    e = _plane_xy([q["strain_plane"] for q in rows])
    scale = float(np.max(np.linalg.norm(e, axis=1))) if len(e) else 1.0
    scale = scale if scale > 0 else 1.0
    env = np.vstack([e, e[:1]]) / scale
    r.log(
        f"{base}/strain_envelope",
        rr.LineStrips2D([env], labels=[f"scale {scale:.3g}"]),
        static=True,
    )
    s = _plane_xy([q["stress_plane"] for q in rows])
    s = s / np.maximum(np.linalg.norm(s, axis=1, keepdims=True), 1e-300)
    r.log(
        f"{base}/stress_directions",
        rr.LineStrips2D([np.array([[0.0, 0.0], p]) for p in s]),
        static=True,
    )
    w = np.array([q["normalized_second_order_work"] for q in rows], float)
    ang = np.array([q["strain_direction_deg"] for q in rows], float)
    o = np.argsort(ang)
    dia = _polar(ang[o], 1.0 + w[o])
    r.log(f"{base}/w2_diagram", rr.LineStrips2D([np.vstack([dia, dia[:1]])]), static=True)
    r.log(f"{base}/w2_zero", rr.LineStrips2D([_circle()], colors=[[150, 150, 150]]), static=True)
    if amplitude is not None:
        r.log(f"{base}/relative_amplitude", rr.Scalars(float(amplitude)), static=True)
    for k, q in enumerate(rows):
        r.set_time("probe", sequence=k)
        r.log(f"{base}/w2", rr.Scalars(float(q["normalized_second_order_work"])))
        r.log(f"{base}/strain_direction_deg", rr.Scalars(float(q["strain_direction_deg"])))
        if "plastic_fraction" in q:
            pf = q["plastic_fraction"]
        else:
            pf = float(
                np.linalg.norm(q["plastic_strain"]) / max(np.linalg.norm(q["strain"]), 1e-300)
            )
        r.log(f"{base}/plastic_fraction", rr.Scalars(float(pf)))


def _plane_blueprint(origin: str, title: str):
    """Layout of the 2D diagrams: one 2D view per campaign / diagram and the time series."""
    import rerun.blueprint as rrb

    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial2DView(name=title, origin=origin),
            rrb.TimeSeriesView(name="series", origin=origin),
            column_shares=[3, 2],
        ),
        collapse_panels=False,
    )


def record_probes(path, result: dict, overwrite: bool = False) -> None:
    """Envelopes and W2 diagrams of a static (:func:`probes.stress_probes.probe_campaign`)
    or dynamic (:func:`probes.stress_probes.dynamic_campaign`) campaign."""
    from openmm_gran.files.recording import Recorder

    bp = _plane_blueprint("/probes", "response envelopes and W2 diagrams (Rendulic plane)")
    with Recorder(
        path, application_id="probes-stress-probes", overwrite=overwrite, blueprint=bp
    ) as rec:
        if result.get("mode") == "dynamic" or "campaigns" in result:
            for i, c in enumerate(result["campaigns"]):
                _log_campaign(rec, f"dynamic_a{i}", c["probes"], c["relative_amplitude"])
        else:
            _log_campaign(rec, "static", result["probes"])
