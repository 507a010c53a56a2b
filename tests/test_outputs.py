"""Readable outputs: CSV column units in the result JSON, C* in a unit that fits, one-line
sub-command help, material option defaults, crack picture scale and outline, a clean demo log."""

import json
import os
import re
import subprocess
import sys

import numpy as np
import pytest

from conftest import MESHES, ROOT
from helpers import grid
from rvehom.averaging import COLUMN_UNITS, CSV_COLUMNS, columns_block, pressure_unit, read_curve

ENV = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
ENV.update(TERM="xterm-256color", COLUMNS="80")     # a colour terminal without a display


def rvehom_cli(*args, timeout=900):
    """`python -m rvehom.cli ARGS` with no display and a colour terminal; the CompletedProcess."""
    return subprocess.run([sys.executable, "-m", "rvehom.cli", *map(str, args)], capture_output=True, text=True,
                          timeout=timeout, env=ENV, cwd=ROOT)


def test_every_curve_column_has_a_unit():
    block = columns_block(CSV_COLUMNS + ("contact", "opened_facets"))
    assert [c["name"] for c in block] == list(CSV_COLUMNS) + ["contact", "opened_facets"]
    assert {c["unit"] for c in block} == {"s", "-", "Pa", "J/m", "count"}
    assert all(c["description"] for c in block)
    with pytest.raises(KeyError, match="sig99"):
        columns_block(("t", "sig99"))
    # the 3D columns have units too (sig33 is a 3D column)
    assert {c["unit"] for c in columns_block(("t", "sig33", "eps23"), dim=3)} == {"s", "Pa", "-"}


def test_strength_json_columns_block_matches_the_csv(tmp_path):
    r = rvehom_cli("strength", "--mesh", MESHES / "laminate_90.msh", "--rate", "100", "--theta", "90",
                   "--strain-end", "1e-3", "--n-output", "20", "-o", tmp_path, "--quiet")
    assert r.returncode == 0, r.stderr
    res = json.loads((tmp_path / "peak.json").read_text())
    head = (tmp_path / "curve.csv").read_text().splitlines()[0].split(",")
    assert [c["name"] for c in res["columns"]] == head == list(read_curve(tmp_path / "curve.csv"))
    assert all(c["unit"] == COLUMN_UNITS[c["name"]][0] for c in res["columns"])


def test_pressure_unit_fits_the_size():
    assert pressure_unit([[2.55e11, 5.4e10], [np.nan, 8.2e10]]) == ("GPa", 1e9)
    assert pressure_unit([3.0e7, -4.5e8]) == ("MPa", 1e6)
    assert pressure_unit([0.0, np.nan]) == ("Pa", 1.0)


def test_C_of_a_soft_cell_is_printed_in_MPa(capsys):
    from rvehom.cli import main
    assert main(["elastic", "--mesh", str(MESHES / "laminate_90.msh"), "--ceramic-E", "60e6",
                 "--polymer-E", "5e6"]) == 0
    out = capsys.readouterr().out
    assert "C* (MPa, Voigt" in out and " MPa, nu* = " in out and "E (MPa)" in out
    row = next(line for line in out.splitlines() if line.startswith("  ") and "." in line)
    assert 1.0 <= abs(float(row.split()[0])) < 1000.0        # C11 in MPa reads between 1 and 1000


def test_top_level_help_lists_every_sub_command_on_one_line():
    from rvehom.cli import COMMANDS
    r = rvehom_cli("--help", timeout=120)
    assert r.returncode == 0
    lines = r.stdout.splitlines()
    for name, (line, _) in COMMANDS.items():
        assert any(ln.split() == [name, *line.split()] for ln in lines), (name, r.stdout)
    assert max(map(len, lines)) <= 80


@pytest.mark.parametrize("sub", ["elastic", "strength"])
def test_every_material_option_shows_its_default(sub):
    r = rvehom_cli(sub, "--help", timeout=120)
    text = " ".join(r.stdout.split())
    for phase in ("ceramic", "polymer"):
        for f in ("E", "nu", "rho", "K_IC", "f_t", "G_f", "f_c", "phi_deg", "G_c"):
            opt = f"--{phase}-{f}"
            # the option itself, not a longer one it is a prefix of (--ceramic-f_t_weibull_m)
            hits = [m.end() for m in re.finditer(re.escape(opt) + r"(?![\w-])", text)]
            assert hits, opt
            after = text[hits[1] if len(hits) > 1 else hits[0]:]      # the help entry, after the usage line
            assert "default" in after.split("--", 1)[0], opt


def test_phase_outline_is_the_interface():
    from rvehom.crack.picture import phase_outline
    cells, coords = grid(4)
    tags = np.where(coords[cells].mean(axis=1)[:, 0] < 0.5, 1, 2)
    edges = phase_outline(cells, tags)
    assert len(edges) == 4
    assert np.allclose(coords[edges][:, :, 0], 0.5)          # every edge on the line x = 0.5
    assert len(phase_outline(cells, np.ones(len(cells)))) == 0


def test_scale_bar_lengths_are_round():
    from rvehom.crack.picture import length_label, scale_bar_length
    assert scale_bar_length(0.0204) == pytest.approx(0.005)
    assert scale_bar_length(0.0353) == pytest.approx(0.005) and scale_bar_length(0.06) == pytest.approx(0.02)
    assert scale_bar_length(2e-4) == pytest.approx(5e-5)
    assert length_label(0.0204) == "20.4 mm" and length_label(5e-5) == "50 um"


def test_crack_picture_renders_off_screen_without_x_server_noise(tmp_path):
    code = ("import numpy as np, sys; sys.path.insert(0, 'tests'); from helpers import grid; "
            "from rvehom.crack.picture import render_crack_picture; c, x = grid(6, 0.02); "
            "t = np.where(x[c].mean(axis=1)[:, 0] < 0.01, 1, 2); "
            f"render_crack_picture({str(tmp_path / 'p.png')!r}, c, x, 1e-5 * x, np.linspace(0, 1, len(c)), "
            "np.zeros((0, 2), int), tags=t)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=ENV, cwd=ROOT, timeout=300)
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "p.png").stat().st_size > 5000
    assert "\x1b" not in r.stdout + r.stderr and "X server" not in r.stdout + r.stderr, r.stderr


@pytest.mark.slow
def test_demo_output_has_no_terminal_codes_and_no_x_server_warning(tmp_path):
    r = rvehom_cli("demo", "--out", tmp_path / "demo")
    assert r.returncode == 0, r.stdout + r.stderr
    both = r.stdout + r.stderr
    assert "\x1b" not in both and "X server" not in both, both
    assert (tmp_path / "demo" / "crack.png").stat().st_size > 10000
    assert "[demo] done" in r.stdout
