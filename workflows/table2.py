"""The paper's Table 2 side by side with ours: rule of mixtures, periodic and simplified implicit.

    python workflows/table2.py [--out out/table2] [--degree 1] [--configs ...] [--vfs 0.90 0.95 0.99]

For each configuration and ceramic fraction it homogenises the committed mesh
meshes/<config>_<VF%>.msh (or builds one with rvehom.mesh.from_config when absent) and
prints a Markdown table (plus pellets at 0.70, the largest fraction they pack to); writes <out>/table2.md and <out>/table2.json (with inputs).
The paper (Table 2) gives one set: empirical 296 GPa / 0.213, implicit 269 GPa / 0.195,
explicit 271 GPa / 0.197, without stating the configuration or fraction it belongs to.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import dolfinx_solver  # noqa: F401,E402
from mpi4py import MPI  # noqa: E402

from rvehom import mesh as rmesh  # noqa: E402
from rvehom.elastic import homogenise  # noqa: E402
from rvehom.materials import MaterialSet  # noqa: E402
from rvehom.provenance import atomic_write_text, provenance, write_json  # noqa: E402

PAPER = {"empirical": (296e9, 0.213), "implicit": (269e9, 0.195), "explicit": (271e9, 0.197)}
CONFIGS = ("laminate", "rectangular", "diamond", "hexagonal")
EXTRA = (("pellets", 0.70),)        # pellets are buildable up to vf 0.72 only
VFS = (0.90, 0.95, 0.99)


def rve_for(config: str, vf: float, mesh_dir: Path):
    """Committed mesh if present, else a generated one (cached)."""
    p = mesh_dir / f"{config}_{round(100 * vf)}.msh"
    return rmesh.load(p) if p.exists() else rmesh.from_config(config, vf)


def rows(configs, vfs, degree: int, mesh_dir: Path, materials: MaterialSet, extra=()) -> list[dict]:
    """One dict per (config, vf): measured vf, rule of mixtures, periodic, simplified (Pa)."""
    out = []
    cases = [(c, vf) for c in configs for vf in vfs] + list(extra)
    for c, vf in cases:
        rve = rve_for(c, vf, mesh_dir)
        per = homogenise(rve, materials, bc="periodic", degree=degree)
        sim = homogenise(rve, materials, bc="simplified", degree=degree)
        rom = per.bounds["rule_of_mixtures"]
        out.append({"config": c, "vf": vf, "vf_measured": per.vf, "mesh": rve.path, "sha256": rve.sha256,
                    "rule_of_mixtures": {"E": rom["E"], "nu": rom["nu"]},
                    "periodic": {"E": per.E_star, "nu": per.nu_star, "C": per.C.tolist(),
                                 "E_22": per.anisotropy["E_star_22"],
                                 "C22_over_C11": per.anisotropy["C22_over_C11"]},
                    "simplified": {"E": sim.E_star, "nu": sim.nu_star},
                    "hs": [per.bounds["hs_lower"]["E"], per.bounds["hs_upper"]["E"]],
                    "ndofs": per.ndofs})
    return out


def markdown(rs: list[dict]) -> str:
    """The Markdown table (GPa, -)."""
    G = 1e9
    e, i, x = PAPER["empirical"], PAPER["implicit"], PAPER["explicit"]
    lines = ["| config | vf | rule of mixtures E (GPa) / nu | periodic implicit E* / nu* | "
             "simplified implicit E* / nu* | periodic E* from C22 | HS bounds E (GPa) |",
             "|---|---|---|---|---|---|---|"]
    for r in rs:
        lines.append(f"| {r['config']} | {r['vf']:.2f} | {r['rule_of_mixtures']['E'] / G:.1f} / "
                     f"{r['rule_of_mixtures']['nu']:.3f} | {r['periodic']['E'] / G:.1f} / {r['periodic']['nu']:.3f} | "
                     f"{r['simplified']['E'] / G:.1f} / {r['simplified']['nu']:.3f} | "
                     f"{r['periodic']['E_22'] / G:.1f} | {r['hs'][0] / G:.1f} - {r['hs'][1] / G:.1f} |")
    lines.append(f"| **paper Table 2** (config/vf not stated) | - | {e[0] / G:.0f} / {e[1]:.3f} | "
                 f"{i[0] / G:.0f} / {i[1]:.3f} (implicit) | - | explicit {x[0] / G:.0f} / {x[1]:.3f} | - |")
    return "\n".join(lines)


def main(argv=None) -> int:
    """Compute, print and write the table."""
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default=str(ROOT / "out" / "table2"))
    p.add_argument("--degree", type=int, default=1, choices=(1, 2))
    p.add_argument("--configs", nargs="+", default=list(CONFIGS))
    p.add_argument("--vfs", nargs="+", type=float, default=list(VFS))
    p.add_argument("--mesh-dir", default=str(ROOT / "meshes"))
    p.add_argument("--no-pellets", action="store_true", help="leave out the pellets 0.70 row")
    a = p.parse_args(argv)
    mats = MaterialSet()
    p_extra = [] if a.no_pellets else EXTRA
    rs = rows(a.configs, a.vfs, a.degree, Path(a.mesh_dir), mats, p_extra)
    if MPI.COMM_WORLD.rank == 0:
        md = markdown(rs)
        print(md)
        out = Path(a.out)
        atomic_write_text(out / "table2.md", md + "\n")
        write_json(out / "table2.json", {"rows": rs, "paper": PAPER,
                                         "inputs": provenance({"materials": mats.to_dict(),
                                                               "degree": a.degree}, MPI.COMM_WORLD.size)})
    return 0


if __name__ == "__main__":
    sys.exit(main())
