"""The figure gallery: registry selection, unavailable/failing demos, and one quick run (S1, 2c)."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest
import scipy.special
from PIL import Image

from epimech.cli import main as cli_main
from epimech.gallery import figures as fg


def panels(demos):
    return [p for d in demos for p in d.panels]


def test_select_ids_ranges_and_whole_figures():
    assert [d.key for d in fg.select("2c")] == ["2c-e"]
    assert [d.key for d in fg.select("s1,2C")] == ["2c-e", "S1"]  # gallery order, case-insensitive
    assert [d.key for d in fg.select("2a,b")] == ["2a,b"]
    assert [d.key for d in fg.select("2")] == ["2a,b", "2c-e"]
    assert [d.key for d in fg.select("5c-e")] == ["5b-f"]
    assert len(fg.select(None)) == len(fg.GALLERY)
    expected = {"2a", "2b", "2c", "2d", "2e", "3b", "4b", "5b", "5c", "5d", "5e", "5f", "S1", "S2", "S3"}
    assert set(panels(fg.GALLERY)) == expected
    for bad in ("7", "2x", "S9", "2c,zz"):
        with pytest.raises(fg.FigureError, match="unknown figure id"):
            fg.select(bad)


def test_cli_unknown_figure_is_a_clear_error(capsys, tmp_path):
    assert cli_main(["figures", "--only", "2c,9z", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "unknown figure id(s): 9z" in err
    assert not any(tmp_path.iterdir())  # nothing was run


def test_demos_and_outputs_are_found_from_the_current_directory(tmp_path, monkeypatch, capsys):
    """No repository path from the package: demos/ of the current directory or --demos; figures go to
    results/figures of the current directory, the committed gallery only with --gallery."""
    demos = Path.cwd() / "demos"
    monkeypatch.chdir(tmp_path)
    assert cli_main(["figures", "--list"]) == 2
    assert "no demo scripts" in capsys.readouterr().err
    assert cli_main(["figures", "--list", "--only", "S1", "--demos", str(demos)]) == 0
    assert "S1     available" in capsys.readouterr().out
    assert fg.output_directory() == tmp_path / "results" / "figures"
    assert fg.output_directory(Path("x")) == tmp_path / "x"
    with pytest.raises(fg.FigureError, match="no docs/"):
        fg.output_directory(gallery=True)
    (tmp_path / "docs").mkdir()
    assert fg.output_directory(gallery=True) == tmp_path / "docs" / "figures"
    with pytest.raises(fg.FigureError, match="not both"):
        fg.output_directory(Path("x"), gallery=True)
    assert not any(p.is_file() for p in tmp_path.rglob("*"))  # nothing was written


def test_missing_script_is_not_available_and_failure_is_reported(tmp_path):
    demos = tmp_path / "demos"
    demos.mkdir()
    (demos / "fails.py").write_text("import sys\nprint('boom')\nsys.exit(3)\n")
    (demos / "lazy.py").write_text("pass\n")
    out = tmp_path / "out"
    missing = fg.FigureDemo("9a", ("9a",), "absent.py", False, "x")
    r = fg.run_demo(missing, out, directory=demos)
    assert r.status == "not available" and not out.exists()
    r = fg.run_demo(fg.FigureDemo("9b", ("9b",), "fails.py", False, "x"), out, directory=demos)
    assert r.status == "failed" and "exit status 3" in r.detail and "boom" in r.log.read_text()
    r = fg.run_demo(fg.FigureDemo("9c", ("9c",), "lazy.py", False, "x", outputs=("fig9c.png",)), out, directory=demos)
    assert r.status == "failed" and "did not write fig9c.png" in r.detail


def test_mpi_demo_command_uses_mpiexec(tmp_path):
    demo = fg.FigureDemo("9d", ("9d",), "x.py", True, "x")
    cmd = fg.command(demo, tmp_path, quick=True, nprocs=2)
    assert cmd[1:3] == ["-n", "2"] and cmd[3] == sys.executable and cmd[-1] == "--quick"
    assert fg.command(demo, tmp_path, nprocs=1)[0] == sys.executable


def check_png(path):
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with Image.open(path) as im:
        im.verify()
    with Image.open(path) as im:
        assert im.size[0] > 200 and im.size[1] > 200
    assert path.stat().st_size < 300_000


def test_quick_gallery_run_writes_s1_and_2c(tmp_path, capsys):
    assert cli_main(["figures", "--quick", "--only", "S1,2c", "--out", str(tmp_path)]) == 0
    assert "2 ok, 0 failed" in capsys.readouterr().out
    for name in ("figS1.png", "fig2c.png", "fig2d.png", "fig2e.png"):
        check_png(tmp_path / name)

    s1 = json.loads((tmp_path / "figS1.json").read_text())
    b = np.array(s1["b"])
    assert b[0] == 0.0 and b[-1] == 1.0 and np.allclose(np.array(s1["one_minus_b"]), 1 - b)
    b_eval = np.maximum(b, s1["b_min_evaluated"])
    assert np.allclose(s1["L_exact"], 4 * scipy.special.ellipe(1 - b_eval**2), rtol=1e-12)
    assert np.allclose(s1["L_euler0"], math.pi * np.sqrt(2 * (1 + b**2)), rtol=1e-13)
    h2 = ((1 - b**2) / (1 + b**2)) ** 2
    assert np.allclose(s1["L_euler2"], math.pi * np.sqrt(2 * (1 + b**2)) * (1 - h2 / 16), rtol=1e-13)
    assert s1["L_exact"][0] == pytest.approx(4.0, rel=1e-12)

    c = json.loads((tmp_path / "fig2c.json").read_text())
    A = np.array(c["A"])
    assert [x["gamma0_sqrt_pi"] for x in c["curves"]] == [-0.5, 0.0, 0.5, 1.0, 1.5]
    K, A0, k = c["K"], c["A0"], c["kappa0"]
    assert 2 * math.pi * k == pytest.approx(0.4) and K == 1.0
    for x in c["curves"]:
        g = x["gamma0_sqrt_pi"]
        f = K / 2 * (A - A0) ** 2 + g * np.sqrt(A) + 0.4 * A  # gamma0 sqrt(pi A) + 2 pi kappa0 A
        assert np.allclose(x["f"], f, rtol=1e-12, atol=1e-14)
        concave = np.array(x["concave"])
        assert np.array_equal(concave, (max(g, 0.0) / (4 * K)) ** (2 / 3) > A)

    d = json.loads((tmp_path / "fig2d.json").read_text())
    c_star = {x["gamma0_sqrt_pi_over_A"]: x["c_star_isotropic"] for x in d["curves"]}
    assert c_star[1.0] == c_star[0.0] == c_star[-1.0] == 0.0
    assert c_star[-1.5] == pytest.approx(math.acosh((1.5 / 1.2) ** 2), abs=1e-9)

    e = json.loads((tmp_path / "fig2e.json").read_text())
    g, kb = np.meshgrid(e["gamma0_bar"], e["kappa0_bar"])
    expected = np.where(g > 4 / math.sqrt(math.pi), 1, np.where(g < -4 * math.sqrt(math.pi) * kb, 2, 0))
    assert np.array_equal(np.array(e["regime_numerical"]), expected)
    assert e["regimes"] == ["homogeneous", "area-unstable", "elongated"]
