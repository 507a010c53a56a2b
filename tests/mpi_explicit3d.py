"""3D explicit pass on N ranks: the rows of a damaged run, for the 1 vs 2 ranks test."""

import json
import sys

from mpi4py import MPI

from rvehom.materials import ceramic
from rvehom.periodic import box_rve
from rvehom.strength import StrengthParams, run_strength

L = 0.0204


def main(out):
    comm = MPI.COMM_WORLD
    mat = ceramic(G_f_given=4000.0)
    rve = box_rve((4, 4, 4), (L, L, L), comm=comm)
    p = StrengthParams(rate=100.0, strain_end=1.2e-3, direction=(1, 0.3, 0, 0, 0, 0.2), refine=False,
                       n_output=30)
    r = run_strength(rve, {1: mat, 2: mat}, p, out + ".csv")
    if comm.rank == 0:
        with open(out, "w") as f:
            json.dump({"peak": r.result["peak"], "rows": [[x["sig11"], x["sig33"], x["dissipated"]] for x in r.hist.rows]}, f)


if __name__ == "__main__":
    main(sys.argv[1])
