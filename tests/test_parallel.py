"""MPI rank-count invariance: the same run on 1 and on 2 ranks agrees to 1e-8."""

from __future__ import annotations

import os
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest
from runs import read_series, run_raw

ROOT = Path(__file__).resolve().parents[1]


def clamped_stretch() -> dict:
    """A non-uniform flow: the stretch with clamped grips (v_y = 0 on left and right)."""
    return {
        "geometry": {"nx": 6, "ny": 6},
        "boundary": [
            {"name": "left", "type": "velocity", "value": [0.0, 0.0]},
            {"name": "right", "type": "velocity", "value": ["lam * x", 0.0]},
        ],
        "loading": {"type": "none"},
        "time": {"t_end": 0.2, "dt": 0.04},
        "output": {"interval": 0},
    }


@pytest.mark.skipif(int(os.environ.get("PMI_SIZE", "1")) > 1, reason="spawns its own 2-rank run")
def test_one_and_two_ranks_agree(tmp_path):
    raw = clamped_stretch()
    raw["boundary"][1]["value"] = ["1.0 * x", 0.0]
    scene = tmp_path / "clamped.toml"
    scene.write_text(_to_toml(raw))
    run_raw(tomllib.loads(scene.read_text()), tmp_path / "np1")
    mpiexec = Path(sys.executable).parent / "mpiexec"
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    r = subprocess.run(
        [
            str(mpiexec),
            "-n",
            "2",
            sys.executable,
            "-m",
            "epimech.cli",
            "run",
            str(scene),
            "--out",
            str(tmp_path / "np2"),
            "--no-progress",
        ],
        capture_output=True,
        text=True,
        env=env,
        timeout=600,
    )
    assert r.returncode == 0, r.stderr
    a, b = read_series(tmp_path / "np1"), read_series(tmp_path / "np2")
    assert len(a["t"]) == len(b["t"]) == 6
    spread = np.max(np.abs(a["M"][-1] - a["M"][0]))
    assert spread > 1e-3  # something happened
    for k in ("c", "M", "sigma", "grad_v", "min_eig_M", "area"):
        assert np.allclose(a[k], b[k], rtol=0, atol=1e-8, equal_nan=True), k
    assert np.std(a["c"]) > 0


def _to_toml(raw: dict) -> str:
    lines = []
    for section, table in raw.items():
        if section == "boundary":
            continue
        lines.append(f"[{section}]")
        for k, v in table.items():
            lines.append(f"{k} = {_val(v)}")
    for b in raw.get("boundary", []):
        lines.append("[[boundary]]")
        for k, v in b.items():
            lines.append(f"{k} = {_val(v)}")
    return "\n".join(lines) + "\n"


def _val(v) -> str:
    if isinstance(v, str):
        return f'"{v}"'
    if isinstance(v, list):
        return "[" + ", ".join(_val(x) for x in v) + "]"
    if isinstance(v, bool):
        return "true" if v else "false"
    return repr(v)
