"""Shared test helpers: the repo's meshes, a runner for `mpirun -n N` sub-processes."""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
MESHES = ROOT / "meshes"


def mpirun_exe() -> str:
    """The mpirun next to the running interpreter (the venv's mpich wheel)."""
    cand = Path(sys.executable).parent / "mpirun"
    if cand.exists():
        return str(cand)
    found = shutil.which("mpirun")
    if not found:
        raise RuntimeError("mpirun not found next to the interpreter nor on PATH")
    return found


def run_mpi(n: int, args: list[str], timeout: float = 600, **kw) -> subprocess.CompletedProcess:
    """Run `mpirun -n n python args...` and fail the test with its output if it fails."""
    cmd = [mpirun_exe(), "-n", str(n), sys.executable, *args]
    env = dict(os.environ, OMP_NUM_THREADS="1")
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=env, cwd=ROOT, **kw)
    if r.returncode != 0:
        pytest.fail(f"{' '.join(cmd)} failed ({r.returncode}):\n{r.stdout[-4000:]}\n{r.stderr[-4000:]}")
    return r


@pytest.fixture
def mpi():
    """Fixture returning run_mpi."""
    return run_mpi
