"""The oedometric reproduction (protocols.reproductions.oedometric): its plan, its measures on
rows computed here, its figure; the whole chain at the tiny size (slow)."""

import json
import math
import subprocess
import sys

import pytest
from pngcheck import assert_png

from protocols import reproduce
from protocols.reproductions import oedometric as ro
from protocols.reproductions.steps import SpecError


def _spec(size="small"):
    return reproduce.load_spec(reproduce.spec_path("oedometric", size), "oedometric")


def test_plan_makes_the_six_states_and_their_cycles():
    spec = _spec()
    steps = ro.plan(spec)
    r = spec["reproduction"]
    assert len(steps) == 2 * 6 * len(r["seeds"])
    for s in steps[0::2]:
        st = s.name.split("-")[2]
        a = s.args
        assert a[a.index("--recipe") + 1] == ro.RECIPE[st[:2]]
        assert a[a.index("--gas-compression") + 1] == (
            "oedometric" if st[2] == "o" else "isotropic"
        )
    for s in steps[1::2]:
        a = s.args
        assert s.module == "protocols.oedometric"
        assert float(a[a.index("--max-axial-stress") + 1]) == 3e7
    bad = json.loads(json.dumps(spec))
    bad["reproduction"]["states"] = ["DHx"]
    with pytest.raises(SpecError, match="states"):
        ro.plan(bad)
    bad["reproduction"].update(states=["DLo"], factor=1.0)
    with pytest.raises(SpecError, match="factor"):
        ro.plan(bad)


def _row(state, seed, level, branch, k0, **kw):
    base = dict(
        state=state,
        seed=seed,
        level=level,
        branch=branch,
        k0=k0,
        k0_eq20=k0,
        k0_eq20_printed=k0,
        k0_normal=k0,
        sigma1=1e4 * 10 ** min(level, 8 - level),
        sigma_xx=0,
        sigma_yy=0,
        phi=0.63,
        e=0.58,
        z=5.0,
        x0=0.05,
        z_star=5.2,
        c2=0.01,
        A2=0,
        A4=0,
        f2=0.01,
        C11=2e8,
        C12=5e7,
        C22=1e8,
        C23=4e7,
        C44=3e7,
        C55=4e7,
        C11_voigt=3e8,
        C22_voigt=2e8,
        C44_voigt=9e7,
        c11_c22=2.0,
        c55_c44=1.3,
        c44v_c44=3.0,
        B_eq11=1e8,
        zero_modes=0,
        file="f.h5",
    )
    base.update(kw)
    return base


def _rows():
    rows = []
    for seed in (1, 2):
        for st in ro.STATES:
            k0_up = 0.9 if st.endswith("i") else 0.6
            for k in range(9):
                branch = "assembled" if k == 0 else ("loading" if k <= 4 else "unloading")
                z = 6.0 - 0.1 * k if st.startswith("DH") and branch != "unloading" else 5.0
                k0 = k0_up if k <= 4 else 1.0 + 0.1 * (k - 4) * (st in ro.K0_ABOVE_1)
                rows.append(
                    _row(
                        st,
                        seed,
                        k,
                        branch,
                        k0,
                        z=z,
                        phi=0.63 + 0.001 * (st.endswith("o")),
                        c44v_c44=3.0 + 0.2 * (st == "DLo" and k == 0) + 0.1 * seed,
                    )
                )
    return rows


def test_measures_on_computed_rows(tmp_path):
    rows = _rows()
    q = ro.k0_quantities(rows)
    # K0 on unloading of the four states rises to 1.4 at the last level
    assert (
        q["k0_unload_max"]["mean"] == pytest.approx(1.4)
        and q["k0_unload_max"]["verdict"] == "agrees"
    )
    assert q["k0_unload_max_top"]["verdict"] == "agrees"
    assert q["eq20_error"]["mean"] == 0.0 and q["eq20_error"]["verdict"] == "agrees"
    assert q["eq20_error_normal"]["mean"] == 0.0
    s = ro.state_quantities(rows)
    assert s["dh_z_not_monotonic"]["mean"] == pytest.approx(0.1)
    assert s["o_minus_i_phi"]["mean"] == pytest.approx(0.001)
    assert s["o_minus_i_phi"]["verdict"] == "agrees"
    m = ro.moduli_quantities(rows)
    assert m["c44v_max"]["values"] == pytest.approx([3.3, 3.4])
    assert "DLo" in m["c44v_max"]["note"] and m["c44v_max"]["verdict"] == "agrees"
    assert m["c11c22_max_o"]["mean"] == 2.0
    # a K0 that stays below 1 on unloading is a disagreement
    low = [dict(r, k0=0.8) if r["branch"] == "unloading" else r for r in rows]
    assert ro.k0_quantities(low)["k0_unload_max"]["verdict"] == "disagrees"
    ro.figure(rows, _spec(), tmp_path / "f.png")
    assert_png(tmp_path / "f.png")
    assert (tmp_path / "f.png").stat().st_size < 150_000


@pytest.mark.slow
def test_chain_at_tiny_size(tmp_path):
    from test_reproductions import _env

    cmd = [
        sys.executable,
        "-m",
        "protocols.reproduce",
        "oedometric",
        "--out",
        str(tmp_path),
        "--size",
        "tiny",
        "--quiet",
    ]
    r = subprocess.run(cmd, env=_env(), capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr
    res = json.loads((tmp_path / "oedometric" / "oedometric.json").read_text())
    assert res["quantities"] and res["cost"]["cpu_s_steps"] > 0
    assert_png(tmp_path / "oedometric" / "oedometric.png")
    rows = res["states"]
    assert {r["state"] for r in rows} == {"LLi", "LLo"}
    # σ1 = 1e5, 1e6 (loading), 1e5 (unloading) after the assembled state, per state
    assert sorted({r["branch"] for r in rows}) == ["assembled", "loading", "unloading"]
    assert all(math.isfinite(r["k0"]) for r in rows)
    r = subprocess.run(cmd, env=_env(), capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    again = json.loads((tmp_path / "oedometric" / "oedometric.json").read_text())
    assert again["cost"]["steps_cached"] == again["cost"]["steps"]
