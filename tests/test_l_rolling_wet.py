"""Recipe L with the rolling resistance in the wet stages only (protocols.assemble
``rolling_wet_only``, ``--rolling-wet-only``; issue 21 item 5).

Fast: 30 grains at 10 kPa, I = 3e-2, one drying stage and the loose criteria of
`Tolerances.fast` (a few seconds a run on one core after the compilation). The final state
has neither the rolling sub-model nor the cohesion; the wet stages rolled (their table rows
are those of the run with the resistance in every stage, bit for bit, and not those of the
run without); the refusals; the runs without the option are unchanged (the new branch is
never taken); a run interrupted in a wet stage or in the final stage resumes from its
checkpoint to the state of the uninterrupted run.
"""

from __future__ import annotations

import numpy as np
import pytest

from protocols import assemble as asm
from protocols.common import Checkpoint, Interrupted, ProtocolError, Tolerances

N, P, SEED = 30, 1e4, 2
P_OVER_A = 0.005


def _run(**kw):
    table, log = [], []
    kw.setdefault("rolling_length", P_OVER_A)
    state, m = asm.assemble(
        "L",
        N,
        P,
        seed=SEED,
        platform="Numba",
        inertial_number=3e-2,
        tol=Tolerances.fast(),
        drying_steps=1,
        table=table,
        log=log.append,
        **kw,
    )
    return state, m, np.array(table), log


@pytest.fixture(scope="module")
def runs():
    """The same tiny L three ways: rolling in the wet stages only, in every stage, none."""
    return {
        "wet": _run(rolling_wet_only=True),
        "every": _run(),
        "none": _run(rolling_length=0.0),
    }


def test_final_state_has_neither_rolling_nor_cohesion(runs):
    state, m, _, log = runs["wet"]
    cm = state.contact_model
    assert m["equilibrated"]
    assert cm.rolling == "none" and cm.cohesion == "none"
    assert cm.rolling_length == 0.0 and cm.rolling_stiffness == 0.0
    assert cm.friction == pytest.approx(0.3)
    assert "contacts/rolling_displacement" not in state.extras
    assert "contacts/bridge_pairs" not in state.extras
    np.testing.assert_allclose(np.diag(state.extras["cell/stress"]), P, rtol=1e-2)
    prot = state.extras["protocol"]
    assert prot["rolling_wet_only"] == 1 and prot["rolling_length_over_a"] == P_OVER_A
    assert prot["rolling"] == "sds"  # the model of the wet stages
    assert "L:final: rolling resistance removed with the menisci" in log
    # the run with the resistance everywhere keeps it, and records no such option
    every = runs["every"][0]
    assert every.contact_model.rolling == "sds"
    assert "rolling_wet_only" not in every.extras["protocol"]


def test_the_wet_stages_rolled(runs):
    """Stage 0 (consolidate) and 1 (dry1): the rows of the run that rolls everywhere, bit
    for bit, not those of the run without rolling; stage 2 (final) differs."""
    wet, every, none = (runs[k][2] for k in ("wet", "every", "none"))
    w, e, n = (t[t[:, 0] < 2] for t in (wet, every, none))
    np.testing.assert_array_equal(w, e)
    assert len(w) != len(n) or not np.array_equal(w, n)
    fw, fe = wet[wet[:, 0] == 2], every[every[:, 0] == 2]
    assert len(fw) and (len(fw) != len(fe) or not np.array_equal(fw, fe))


def test_the_stages_say_where_the_rolling_goes():
    spec = _spec()
    assert not any(s.remove_rolling for s in asm.recipe_stages(spec))
    spec = _spec(rolling_wet_only=True)
    st = asm.recipe_stages(spec)
    assert [s.name for s in st if s.remove_rolling] == ["final"]
    st = asm.recipe_stages(_spec(rolling_wet_only=True, consolidation_pressure=4 * P))
    assert [s.name for s in st if s.remove_rolling] == ["removal", "final"]
    assert [s.name for s in st if s.remove_menisci] == ["removal", "final"]


def _spec(**kw):
    """The AssemblySpec of recipe L of test_protocols_assemble, at this file's size and with
    the rolling resistance."""
    from test_protocols_assemble import _spec as assembly_spec

    base = dict(grains=N, pressure=P, seed=SEED, assembly_friction=0.3, drying_steps=1)
    return assembly_spec("L", **{**base, "rolling_length": P_OVER_A, **kw})


@pytest.mark.parametrize(
    "recipe,kw,word",
    [
        ("D", dict(rolling_length=P_OVER_A), "recipe L"),
        ("L", dict(rolling_length=0.0), "--rolling-length"),
        ("L", dict(rolling_length=P_OVER_A, keep_menisci=True), "--keep-menisci"),
    ],
)
def test_bad_uses_are_refused_before_anything_runs(recipe, kw, word, tmp_path):
    with pytest.raises(ProtocolError, match=word):
        asm.assemble(recipe, N, P, platform="Numba", rolling_wet_only=True, **kw)
    out = tmp_path / "never.h5"
    argv = ["--recipe", recipe, "--grains", str(N), "--pressure", "1e4", "--out", str(out)]
    argv += ["--rolling-wet-only", "--rolling-length", str(kw["rolling_length"])]
    argv += ["--keep-menisci"] if kw.get("keep_menisci") else []
    rc = asm.main(argv)
    assert rc == 2 and not out.exists()
    assert not (tmp_path / "never.checkpoint.h5").exists()


def test_without_the_option_nothing_changes(runs, monkeypatch):
    """--rolling-length alone: the new branch is never taken, and the run is that of the
    parameters of before, bit for bit (the same positions with the option given False)."""

    def never(state):
        raise AssertionError("without_rolling called without --rolling-wet-only")

    monkeypatch.setattr(asm, "without_rolling", never)
    state, _, table, _ = _run(rolling_wet_only=False)
    every, _, t_every, _ = runs["every"]
    np.testing.assert_array_equal(state.position, every.position)
    np.testing.assert_array_equal(table, t_every)
    state, *_ = _run(rolling_length=0.0)
    np.testing.assert_array_equal(state.position, runs["none"][0].position)


class _StopIn:
    """A recording that raises KeyboardInterrupt (Ctrl-C) at the second check of the first
    stage whose model is ``wet`` (cohesive) or dry: the runner writes its checkpoint."""

    def __init__(self, wet: bool):
        self.wet, self.seen = wet, 0

    def frame(self, sim, **kw):
        if (sim.static.contact_model().cohesion != "none") == self.wet:
            self.seen += 1
            if self.seen == 2:
                raise KeyboardInterrupt


@pytest.mark.parametrize("wet", [True, False], ids=["in-consolidate", "in-final"])
def test_interrupted_then_resumed_equals_uninterrupted(runs, tmp_path, wet):
    ref = runs["wet"][0]
    params = dict(recipe="L", rolling_length=P_OVER_A, rolling_wet_only=True)
    ck = Checkpoint(tmp_path / "L.h5", 1e9, enabled=True, params=params)
    with pytest.raises(Interrupted):
        _run(rolling_wet_only=True, checkpoint=ck, recording=_StopIn(wet))
    assert ck.path.exists()
    ck = Checkpoint(tmp_path / "L.h5", 1e9, enabled=True, params=params)
    state, m, _, log = _run(rolling_wet_only=True, checkpoint=ck, resume=True)
    assert any(line.startswith("resuming recipe L") for line in log)
    assert state.contact_model.rolling == "none" and state.step == ref.step
    np.testing.assert_array_equal(state.position, ref.position)
