"""The main command's first stages (mesh + elastic) on the embedded default scene."""

import json
import subprocess
import sys


def test_demo_mesh_and_elastic_stages(tmp_path):
    out = tmp_path / "demo"
    r = subprocess.run([sys.executable, "-m", "rvehom.cli", "demo", "--out", str(out), "--skip-strength"],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "[mesh]" in r.stdout and "E* =" in r.stdout
    d = json.loads((out / "elastic.json").read_text())
    b = d["bounds"]
    # the default rectangular cell is square-symmetric and nearly isotropic: E* inside HS
    assert b["hs_lower"]["E"] < d["E_star"] < b["hs_upper"]["E"]
    assert len(d["inputs"]["mesh"]["sha256"]) == 64 and d["inputs"]["materials"]["ceramic"]["E"] == 304e9
    assert (out / "rectangular_95.msh").exists()
