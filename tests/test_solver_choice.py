"""`solver="auto"` (the default of homogenise and `rvehom elastic`) and the memory guard of a direct
3D solve: auto picks MUMPS for 2D and small 3D cells and CG + GAMG for large 3D cells; a direct 3D
solve whose memory estimate exceeds what the machine has is refused before the factorisation."""

import json

import numpy as np
import pytest

import dolfinx_solver  # noqa: F401

from conftest import MESHES
from rvehom import mesh
from rvehom.elastic import (AUTO_DIRECT_MAX_DOFS_3D, direct_memory_estimate, homogenise, resolve_solver)
from rvehom.errors import InputError

HEX3D = MESHES / "3d" / "hexagonal_3d_80.msh"


def test_resolve_solver_rules():
    assert resolve_solver("auto", 2, 10**7, 1, 2)[0] == "direct"       # 2D: always MUMPS
    assert resolve_solver("auto", 3, AUTO_DIRECT_MAX_DOFS_3D, 1, 1)[0] == "direct"
    s, why = resolve_solver("auto", 3, AUTO_DIRECT_MAX_DOFS_3D + 1, 1, 1)
    assert s == "iterative" and "auto" in why and str(AUTO_DIRECT_MAX_DOFS_3D) in why
    assert resolve_solver("iterative", 3, 10, 1, 1) == ("iterative", "given")
    assert resolve_solver("iterative", 3, 10**8, 1, 1, available=1.0) == ("iterative", "given")
    # the non-periodic kinds stop CG on the residual (C* error ~1e-3 at the 3D rtol): auto stays direct
    s, why = resolve_solver("auto", 3, 10**6, 1, 2, available=1e12, bc="kinematic")
    assert s == "direct" and "kinematic" in why
    with pytest.raises(InputError, match="auto -> direct"):
        resolve_solver("auto", 3, 10**6, 1, 2, available=1e9, bc="traction")
    # the memory model grows with dofs, degree and ranks, and covers the measured peaks
    assert direct_memory_estimate(329_000, 1, 1) >= 5.04e9
    assert direct_memory_estimate(329_000, 1, 2) >= 6.63e9
    assert direct_memory_estimate(250_000, 2, 2) >= 9.75e9
    assert direct_memory_estimate(1_029_003, 1, 2) > 25e9         # the run the kernel killed
    assert direct_memory_estimate(145_000, 1, 1) < direct_memory_estimate(145_000, 2, 1)


def test_direct_3d_refused_when_it_cannot_fit():
    with pytest.raises(InputError) as e:
        resolve_solver("direct", 3, 1_029_003, 1, 2, available=23e9)
    msg = str(e.value)
    assert "solver" in msg and "'direct'" in msg and "1029003" in msg and "GB" in msg and "iterative" in msg
    # the same cell fits a bigger machine; a 2D cell is never estimated
    assert resolve_solver("direct", 3, 1_029_003, 1, 2, available=64e9)[0] == "direct"
    assert resolve_solver("direct", 2, 10**8, 1, 2, available=1.0)[0] == "direct"


def test_auto_default_on_a_small_3d_cell_is_direct_and_recorded(tmp_path):
    rve = mesh.load(HEX3D, cache=False)
    r = homogenise(rve)
    assert r.ndofs <= AUTO_DIRECT_MAX_DOFS_3D
    assert r.solver == "direct" and r.checks["solver_choice"].startswith("auto: direct")
    assert r.inputs["options"]["solver_asked"] == "auto"
    it = homogenise(rve, solver="iterative")
    assert it.checks["solver_choice"] == "given"
    assert np.abs(it.C - r.C).max() / np.abs(r.C).max() < 3e-6


def test_cli_refuses_an_impossible_direct_solve_with_one_line(tmp_path, monkeypatch, capsys):
    """A direct 3D solve that does not fit: exit 2, one line naming the option, nothing written."""
    from rvehom import elastic
    from rvehom.cli import main
    monkeypatch.setattr(elastic, "available_memory", lambda: 1e6)     # a 1 MB machine
    out = tmp_path / "r.json"
    assert main(["elastic", "--mesh", str(HEX3D), "--solver", "direct", "--json", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "solver" in err and "GB" in err and not out.exists()
    monkeypatch.undo()
    assert main(["elastic", "--mesh", str(HEX3D), "--json", str(out), "--quiet"]) == 0
    assert json.loads(out.read_text())["checks"]["solver_choice"].startswith("auto: direct")
