"""Reading a large 3D .msh: the .msh path by phase, and the binary copy (rvehom.meshcache).

    mpirun -n 2 python bench/mesh_read.py MESH.msh [--json bench/mesh_read.json]
    python bench/mesh_read.py --render bench/mesh_read.json          (markdown)

Phases of the .msh path (rank 0 unless stated; max over ranks for the collective ones): gmsh's
reader (open_model), the file checks (rvehom.mshcheck.inspect_model), the SHA-256 of the file,
dolfinx.io.gmsh.model_to_mesh (dual graph, partition, distribution, topology, tags; collective)
and the distributed cross-check (rvehom.mesh.distributed_summary; collective). Then
rvehom.mesh.load end to end: cache=False (the .msh), cache=True after deleting the copies (reads
the .msh and writes the copy and this rank count's partition: cold), and twice more (from the
copy: hit). The machine load is recorded before each.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))


def load_avg() -> str:
    """The 1/5/15-minute load averages."""
    return " ".join(f"{v:.2f}" for v in os.getloadavg())


def render(path: str) -> str:
    """Markdown tables of a --json file."""
    d = json.loads(Path(path).read_text())
    m = d["machine"]
    lines = [f"`{d['command']}` ({d['cells']} tetrahedra, {d['ranks']} ranks, {m.get('cpu', '?')}, {m.get('cpus')} cores, "
             f"{d['created']}):", "", "| .msh path, phase | s | load before |", "|---|---|---|"]
    lines += [f"| {k} | {v:.2f} | {d['phase_load'][k]} |" for k, v in d["phases"].items()]
    lines += ["", "| rvehom.mesh.load | cache | partition | s | load before |", "|---|---|---|---|---|"]
    lines += [f"| {r['mode']} | {r['cache']} | {r['partition'] or '-'} | {r['s']:.2f} | {r['load_before']} |"
              for r in d["loads"]]
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    """Time the phases and the loads."""
    if argv is None and len(sys.argv) > 2 and sys.argv[1] == "--render":
        print(render(sys.argv[2]))
        return 0
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("mesh")
    p.add_argument("--json", default=None)
    a = p.parse_args(argv)

    import dolfinx_solver  # noqa: F401
    from dolfinx.io import gmsh as dgmsh
    from mpi4py import MPI

    from rvehom import mesh as rmesh, mshcheck as mc
    from rvehom.provenance import file_sha256, machine_info, write_json

    comm = MPI.COMM_WORLD
    path = Path(a.mesh)
    phases, phase_load = {}, {}

    def timed(name, fn, collective):
        phase_load[name] = load_avg()
        t0 = time.perf_counter()
        out = fn()
        dt = time.perf_counter() - t0
        phases[name] = comm.allreduce(dt, op=MPI.MAX) if collective else dt
        return out

    report = None
    if comm.rank == 0:
        mc.gmsh_session()
        timed("gmsh reader (open_model)", lambda: mc.open_model(path), False)
        report, _ = timed("file checks (inspect_model)", lambda: mc.inspect_model(
            path, mc.PERIODIC_TOL_REL, mc.MIN_ANGLE_DEG, True), False)
        timed("SHA-256 of the file", lambda: file_sha256(path), False)
    report = comm.bcast(report, root=0)
    import gmsh
    data = timed("model_to_mesh (collective)", lambda: dgmsh.model_to_mesh(
        gmsh.model if comm.rank == 0 else None, comm, 0, gdim=3), True)
    if comm.rank == 0:
        mc.gmsh_close(True, None)
    timed("distributed cross-check (collective)", lambda: rmesh.distributed_summary(
        data.mesh, data.cell_tags, data.facet_tags, comm), True)
    data = None  # noqa: F841 - free the mesh before the loads
    if comm.rank == 0:
        for old in path.parent.glob(f"{path.name}.*.npz"):
            old.unlink()
    comm.barrier()
    loads = []
    for mode, cache in (("cache=False", False), ("cache=True", True), ("cache=True", True), ("cache=True", True)):
        before = load_avg()
        t0 = time.perf_counter()
        r = rmesh.load(path, comm, cache=cache)
        dt = comm.allreduce(time.perf_counter() - t0, op=MPI.MAX)
        loads.append({"mode": mode, "cache": r.report["cache"], "partition": r.report.get("cache_partition"),
                      "s": dt, "load_before": before})
        if comm.rank == 0:
            print(loads[-1], flush=True)
        r = None  # noqa: F841
    if comm.rank == 0:
        out = {"mesh": str(path), "cells": report["cells"], "ranks": comm.size, "phases": phases,
               "phase_load": phase_load, "loads": loads, "machine": machine_info(),
               "created": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
               "command": " ".join([f"mpirun -n {comm.size} python"] + sys.argv)}
        print(json.dumps(out["phases"]), flush=True)
        if a.json:
            write_json(a.json, out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
