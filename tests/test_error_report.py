"""Errors of a run on several ranks reach the user once (rvehom.cli._report)."""

import subprocess
import sys

from conftest import ROOT, mpirun_exe, run_mpi


def _mpirun2(*args):
    """`mpirun -n 2 python args...` from the repository root, whatever its exit code."""
    return subprocess.run([mpirun_exe(), "-n", "2", sys.executable, *args], capture_output=True, text=True,
                          timeout=300, cwd=ROOT)


def _lines(r):
    return [x for x in r.stderr.splitlines() if x.startswith("rvehom x:")]


def test_a_collective_error_is_printed_once():
    assert _lines(run_mpi(2, ["tests/mpi_error_report.py", "same"])) == ["rvehom x: error: the same"]


def test_different_lines_are_printed_with_their_ranks():
    got = _lines(run_mpi(2, ["tests/mpi_error_report.py", "differ"]))
    assert sorted(got) == ["rvehom x: error: rank line 0 (rank 0)", "rvehom x: error: rank line 1 (rank 1)"]


def test_an_error_on_one_rank_is_printed_by_that_rank_and_ends_the_job():
    """The other rank waits in a collective: the job ends (no hang) with the error's exit code."""
    r = _mpirun2("tests/mpi_error_report.py", "one")
    assert r.returncode == 2
    got = _lines(r)
    assert len(got) == 1 and got[0].startswith("rvehom x: error: only here (rank 1;") and "aborted" in got[0]


def test_cli_error_under_mpirun_once():
    """A bad option seen by both ranks of `mpirun -n 2 rvehom ...`: exit 2, one line."""
    r = _mpirun2("-m", "rvehom.cli", "strength", "--mesh", "meshes/rectangular_95.msh", "--static", "--rate", "10")
    assert r.returncode == 2
    err = [x for x in r.stderr.splitlines() if x.startswith("rvehom strength: error:")]
    assert len(err) == 1 and "--rate" in err[0]
