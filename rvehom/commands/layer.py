"""`rvehom layer SCENE.toml -o DIR [--model resolved|homogenised|both]`: the macro check of a card.

    rvehom layer workflows/scenes/layer_tension.toml -o out/layer --model both

A layer of NX x NY cells two ways on the same outline, load and explicit engine: the RVE mesh
tiled (resolved) and a coarse mesh with the homogenised law (C* of the cell, sigma_t and G_f
of the card). Writes DIR/layer.json (errors, wall_s, speedup), curves_*.csv, curves.png and
damage_*.png (docs/layer.md). Runs under mpirun -n N (the same curves on any rank count).
`--fracture` (or the scene's [layer] fracture = true): failed facets of the resolved model open as
discrete cracks with penalty contact (crack_resolved.png); the homogenised model keeps its crack band.
"""

from __future__ import annotations


def add_arguments(p) -> None:
    """Options of `rvehom layer`."""
    from ..layer import MODELS
    p.add_argument("scene", metavar="SCENE.toml", help="layer scene ([cell], [layer], [card]; docs/layer.md)")
    p.add_argument("-o", "--out", required=True, metavar="DIR", help="output folder (layer.json, PNGs, CSVs)")
    p.add_argument("--model", choices=MODELS, default="both", help="which model(s) to run (default both)")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    from .options import add_fracture_arguments
    add_fracture_arguments(p, outputs=False, search=False)


def run(args) -> int:
    """Run the scene and write the outputs; print the errors and the speed-up."""
    from pathlib import Path

    from mpi4py import MPI

    from ..layer import load_layer_scene, run_scene, write_outputs
    from .options import check_outputs, fracture_params_from_args
    scene = load_layer_scene(args.scene)
    fracture = fracture_params_from_args(args)      # None: the scene's ([layer] fracture)
    out_dir = Path(args.out)
    check_outputs({"-o layer.json": out_dir / "layer.json"}, {"SCENE.toml": args.scene})
    root = MPI.COMM_WORLD.rank == 0
    say = (lambda m: None) if (args.quiet or not root) else print
    out = run_scene(scene, args.model, progress=say, fracture=fracture)
    if not root:                      # every rank holds the same results: rank 0 writes them
        return 0
    res = write_outputs(scene, out, out_dir)
    for name, s in res["models"].items():
        pk = s.get("peak_load_N_per_m")
        ff = s.get("first_failure")
        ks = s["stiffness_static_N_per_m2"]
        say(f"{name:12s} {s['elements']:7d} {'quadrilaterals' if s.get('element') == 'quad' else 'triangles'}, "
            f"{s['steps']:6d} steps, {s['wall_s']:.2f} s on {s.get('ranks', 1)} rank(s)"
            + (f"; K_static {ks:.4g} N/m/m" if ks is not None else "")
            + (f", peak {pk:.4g} N/m" if pk is not None else "")
            + (f", first failure t {ff['t']:.3e} s at x {ff['x']:.4g} m" if ff else ", no failure"))
        fr = s.get("fracture")
        if fr and fr.get("enabled"):
            say(f"{'':12s} discrete fracture: {fr['opened_facets']} opened facets ({fr['crack_length_m'] * 1e3:.4g} mm "
                f"of crack), {fr['contact_pairs']} contact pairs, {fr['events']} events; contact work "
                f"{fr['contact_work']:.4g} J/m (stored {fr['contact_stored']:.3g}, dissipated "
                f"{fr['contact_dissipated']:.4g}); energy balance error {s['energy_balance_error']:.2%}")
        elif fr:
            say(f"{'':12s} {fr['note']}")
    if res.get("errors"):
        e = {k: v for k, v in res["errors"].items() if v is not None}
        say("errors (homogenised vs resolved): " + ", ".join(
            f"{k} {v:+.3f}" if k.endswith("_over_Lx") else f"{k} {v:+.3%}" for k, v in e.items()))
        say(f"speed-up {res['speedup']:.1f}x")
    say(f"wrote {out_dir / 'layer.json'}")
    return 0
