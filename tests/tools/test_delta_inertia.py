"""The eq. 19 figure script (tools.emulated.delta_inertia): its file, its figures, its errors."""

from __future__ import annotations

import json

import pytest

from tools.emulated import delta_inertia


def test_script_writes_the_png_and_reports_the_inertia_per_cycle_and_motor(tmp_path, capsys):
    out = tmp_path / "inertia.png"
    assert delta_inertia.main(["--out", str(out), "--json", "--grid", "21"]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    data = json.loads(capsys.readouterr().out)
    # I_A / j^2 by hand from Table 2: (0.0422 + 14^2 6.25e-4 + 2/3 0.773 0.375^2) / 14^2
    assert data["pose_independent_kgm2"] == pytest.approx(0.23716875 / 196, rel=1e-12)
    names = [c["name"] for c in data["cycles"]]
    assert names == ["adept_0deg", "adept_30deg"]
    for c in data["cycles"]:
        for m in c["motors"]:
            assert data["pose_independent_kgm2"] < m["min_kgm2"] <= m["mean_kgm2"] <= m["max_kgm2"]
    # mirror symmetry: the 0 deg path (along x) is mirrored by x -> -x, which swaps chains 1 and 3;
    # the 30 deg path is mirrored about its own line, which swaps chains 1 and 2
    m0, m30 = data["cycles"][0]["motors"], data["cycles"][1]["motors"]
    assert m0[0]["max_kgm2"] == pytest.approx(m0[2]["max_kgm2"], rel=1e-9)
    assert m30[0]["max_kgm2"] == pytest.approx(m30[1]["max_kgm2"], rel=1e-9)
    assert m0[1]["max_kgm2"] != pytest.approx(m0[0]["max_kgm2"], rel=1e-3)


def test_script_refuses_a_missing_folder_and_a_coarse_grid(tmp_path, capsys):
    assert delta_inertia.main(["--out", str(tmp_path / "no" / "x.png")]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert delta_inertia.main(["--grid", "3"]) == 2
    assert "--grid" in capsys.readouterr().err
