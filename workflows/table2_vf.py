"""The vf ~0.977 hypothesis for the paper's Table 2: at which ceramic fraction do square tiles
give the paper's implicit E* = 269 GPa, and what are nu* and C11 there?

    python workflows/table2_vf.py [--target 269e9] [--config rectangular] [--lo 0.95] [--hi 0.995]
                                  [--tol 2e-4] [--h-ceramic M] [-o out/table2_vf.json]

Bisection on vf (rvehom.studies.vf_for_E; each step meshes the cell with the default sizes
unless --h / --h-ceramic, and homogenises it, periodic, P1, Table 1 phases). Prints one line
per step and the result beside the paper (E* 269 GPa, nu* 0.195, 295 GPa "from the
stress-strain curve" = C11 of a uniaxial-strain test); writes the JSON with its inputs.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import dolfinx_solver  # noqa: F401,E402
from mpi4py import MPI  # noqa: E402

from rvehom import studies  # noqa: E402
from rvehom.provenance import provenance, write_json  # noqa: E402


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--target", type=float, default=269e9, help="E* to reach, Pa (default the paper's 269e9)")
    p.add_argument("--config", default="rectangular")
    p.add_argument("--lo", type=float, default=0.95)
    p.add_argument("--hi", type=float, default=0.995)
    p.add_argument("--tol", type=float, default=2e-4)
    p.add_argument("--h", type=float, default=None)
    p.add_argument("--h-ceramic", type=float, default=None)
    p.add_argument("-o", "--out", default="out/table2_vf.json")
    a = p.parse_args(argv)
    r = studies.vf_for_E(a.target, a.config, a.lo, a.hi, a.tol, h=a.h, h_ceramic=a.h_ceramic)
    if MPI.COMM_WORLD.rank == 0:
        for s in r["steps"]:
            print(f"vf {s['vf']:.5f}: E* {s['E_star'] / 1e9:.2f} GPa, nu* {s['nu_star']:.4f}, C11 {s['C11'] / 1e9:.2f} GPa")
        print(f"{a.config}: E* = {r['E_star'] / 1e9:.2f} GPa at vf {r['vf']:.4f}: nu* {r['nu_star']:.4f} "
              f"(paper 0.195), C11 {r['C11'] / 1e9:.1f} GPa (paper 'from the curve' 295); {r['wall_s']:.1f} s")
        write_json(a.out, {**r, "inputs": provenance(vars(a))})
        print(f"-> {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
