"""Volume averages, stress-strain curves, energy balance and peak detection. SI units.

The averages themselves are computed by the explicit model (rvehom.explicit.ExplicitRVE:
<sig> = sum(area sig)/V, <eps> likewise; reaction-based stress R/b for the simplified kind).
This module holds what works on the resulting rows: the CSV writer (flushed row by row
so a blow-up keeps the history), the reader, the energy balance error, the peak (the
specimen's strength, section 5.2) and `plot_curve(csv_path, png_path)`.
"""

from __future__ import annotations

import csv
import os
from pathlib import Path

import numpy as np

#: the curve CSV columns, in order
CSV_COLUMNS = ("t", "eps11", "eps22", "eps12", "sig11", "sig22", "sig12", "kinetic", "elastic",
               "dissipated", "damping", "external", "damaged_cells")

#: the curve CSV columns of a 3D cell (energies in J, not J/m)
CSV_COLUMNS_3D = ("t", "eps11", "eps22", "eps33", "eps23", "eps13", "eps12", "sig11", "sig22", "sig33", "sig23",
                  "sig13", "sig12", "kinetic", "elastic", "dissipated", "damping", "external", "damaged_cells")

INT_COLUMNS = ("damaged_cells", "opened_facets")

#: unit and meaning of every curve column (energies per unit thickness; eps12 the tensor shear)
COLUMN_UNITS = {
    "t": ("s", "time"),
    "eps11": ("-", "macro strain xx"),
    "eps22": ("-", "macro strain yy"),
    "eps12": ("-", "macro strain xy, tensor shear gamma12/2"),
    "sig11": ("Pa", "average stress xx (simplified bc: reaction R_right,x / b)"),
    "sig22": ("Pa", "average stress yy (simplified bc: reaction R_top,y / a)"),
    "sig12": ("Pa", "average stress xy"),
    "kinetic": ("J/m", "kinetic energy per unit thickness"),
    "elastic": ("J/m", "elastic (stored) energy per unit thickness"),
    "dissipated": ("J/m", "energy dissipated by damage per unit thickness"),
    "damping": ("J/m", "energy taken by mass-proportional damping per unit thickness"),
    "external": ("J/m", "external work of the macro strain per unit thickness"),
    "damaged_cells": ("count", "cells with damage > 0"),
    "contact": ("J/m", "work of the crack-face contact forces per unit thickness"),
    "opened_facets": ("count", "facets opened by discrete fracture so far"),
    "eps33": ("-", "macro strain zz (3D)"),
    "eps23": ("-", "macro strain yz, tensor shear gamma23/2 (3D)"),
    "eps13": ("-", "macro strain xz, tensor shear gamma13/2 (3D)"),
    "sig33": ("Pa", "average stress zz (3D)"),
    "sig23": ("Pa", "average stress yz (3D)"),
    "sig13": ("Pa", "average stress xz (3D)"),
}
#: units of the energy columns of a 3D cell (whole-cell energies)
UNITS_3D = {k: "J" for k in ("kinetic", "elastic", "dissipated", "damping", "external", "contact")}


def curve_columns(dim: int) -> tuple:
    """The CSV columns of a dim-D cell's curve."""
    return CSV_COLUMNS if dim == 2 else CSV_COLUMNS_3D


def stress_names(direction) -> tuple:
    """The Voigt stress keys of a direction (3 components: 2D, 6: 3D)."""
    return ("sig11", "sig22", "sig12") if len(direction) == 3 else \
        ("sig11", "sig22", "sig33", "sig23", "sig13", "sig12")


def columns_block(columns, dim: int = 2) -> list[dict]:
    """The `columns` block of a result JSON: each CSV column in order with its unit and meaning."""
    unknown = [c for c in columns if c not in COLUMN_UNITS]
    if unknown:
        raise KeyError(f"curve columns without a unit in COLUMN_UNITS: {unknown}")
    units = {c: (UNITS_3D.get(c, COLUMN_UNITS[c][0]) if dim == 3 else COLUMN_UNITS[c][0]) for c in columns}
    return [{"name": c, "unit": units[c], "description": COLUMN_UNITS[c][1].replace(" per unit thickness", "")
             if dim == 3 else COLUMN_UNITS[c][1]} for c in columns]


#: pressure units for printing moduli and stresses, largest first
PRESSURE_UNITS = (("GPa", 1e9), ("MPa", 1e6), ("kPa", 1e3), ("Pa", 1.0))


def pressure_unit(values) -> tuple[str, float]:
    """The unit (name, Pa per unit) in which the largest finite |value| (Pa) reads between 1 and
    1000: GPa for a ceramic C*, MPa for a soft polymer cell; Pa when all are zero or non-finite."""
    a = np.abs(np.asarray(values, float))
    a = a[np.isfinite(a)]
    top = float(a.max()) if a.size else 0.0
    for name, f in PRESSURE_UNITS:
        if top >= f:
            return name, f
    return "Pa", 1.0


def energy_balance_error(row: dict) -> float:
    """The row's energy balance error (the model's `energy_error` when present), else
    |external - (kinetic + elastic + dissipated + damping + contact)| / max(external, total)."""
    if "energy_error" in row:
        return float(row["energy_error"])
    tot = sum(float(row.get(k, 0.0)) for k in ("kinetic", "elastic", "dissipated", "damping", "contact"))
    ext = float(row["external"])
    return abs(ext - tot) / max(abs(ext), tot, 1e-300)


def loading_measure(rows, direction) -> np.ndarray:
    """Stress projected on the strain direction (Pa) per row: sig11 d1 + sig22 d2 + sig12 d3 in
    2D, the six Voigt components in 3D, over the length of the direction's normal part."""
    d = np.asarray(direction, float)
    if len(d) == 3:
        n = np.linalg.norm(d[:2]) or 1.0
        return np.array([(r["sig11"] * d[0] + r["sig22"] * d[1] + r["sig12"] * d[2]) / n for r in rows])
    keys = stress_names(d)
    n = np.linalg.norm(d[:3]) or 1.0
    return np.array([sum(r[k] * d[i] for i, k in enumerate(keys)) / n for r in rows])


def find_peak(rows, direction) -> dict | None:
    """The row of largest stress along the loading direction (the strength, section 5.2)."""
    if not rows:
        return None
    s = loading_measure(rows, direction)
    i = int(np.argmax(s))
    r = rows[i]
    keys = stress_names(direction)
    out = {k: float(r[k]) for k in (*keys, *(k.replace("sig", "eps") for k in keys), "t")}
    out["index"] = i
    out["measure"] = float(s[i])
    out["post_peak_drop"] = float(1.0 - s[-1] / s[i]) if s[i] > 0 else 0.0
    out["at_end"] = i == len(rows) - 1          # no drop yet: the run ended before any failure
    return out


def max_energy_error(rows, until_t: float | None = None) -> float:
    """Largest energy balance error over rows (up to time until_t)."""
    errs = [energy_balance_error(r) for r in rows if until_t is None or r["t"] <= until_t + 1e-300]
    return float(max(errs)) if errs else 0.0


class CurveWriter:
    """CSV writer of the curve, one flushed row per output step (rank 0 writes)."""

    def __init__(self, path, comm=None, append: bool = False, columns=CSV_COLUMNS):
        self.columns = tuple(columns)
        self.enabled = comm is None or comm.rank == 0
        self.path = Path(path)
        self._f = None
        if self.enabled:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            new = not (append and self.path.exists())
            self._f = open(self.path, "w" if new else "a", newline="")
            if new:
                self._f.write(",".join(self.columns) + "\r\n")
                self._f.flush()

    def write(self, row: dict) -> None:
        """Append one whole row (the CSV columns) and flush; a failed write (disk full) is cut
        back to the last whole row and raised as an OSError naming the file."""
        if self._f is None:
            return
        line = ",".join(str(int(row[k])) if k in INT_COLUMNS else repr(float(row[k])) for k in self.columns)
        pos = self._f.tell()
        try:
            self._f.write(line + "\r\n")
            self._f.flush()
        except OSError as e:
            f, self._f = self._f, None
            for undo in (lambda: os.ftruncate(f.fileno(), pos), f.close):   # drop the cut row (unbuffered)
                try:
                    undo()
                except OSError:
                    pass
            raise OSError(e.errno, f"cannot write {self.path}: {e.strerror} (rows so far kept)") from None

    def close(self) -> None:
        """Close the file."""
        if self._f is not None:
            self._f.close()
            self._f = None


def read_curve(path) -> dict[str, np.ndarray]:
    """Read a curve CSV into column arrays."""
    with open(path, newline="") as f:
        r = csv.reader(f)
        head = next(r)
        data = [list(map(float, row)) for row in r if row]
    a = np.array(data).reshape(-1, len(head))
    return {h: a[:, i] for i, h in enumerate(head)}


def plot_curve(csv_path, png_path, title: str | None = None) -> Path:
    """Stress-strain curve (and energies) of a curve CSV as a PNG (matplotlib Agg)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    c = read_curve(csv_path)
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(10, 4))
    e = np.hypot(c["eps11"], c["eps22"])
    for k, lab in (("sig11", r"$\sigma_{11}$"), ("sig22", r"$\sigma_{22}$"), ("sig12", r"$\sigma_{12}$")):
        if np.any(c[k] != 0):
            ax.plot(e * 1e3, c[k] / 1e6, label=lab)
    ax.set_xlabel(r"macro strain magnitude $|\bar\varepsilon|$ (1e-3)")
    ax.set_ylabel("average stress (MPa)")
    ax.grid(True, alpha=0.3)
    ax.legend()
    for k in ("external", "kinetic", "elastic", "dissipated", "damping"):
        if np.any(c[k] != 0):
            ax2.plot(c["t"] * 1e6, c[k], label=k)
    ax2.set_xlabel(r"t ($\mu$s)")
    ax2.set_ylabel("energy (J/m)")
    ax2.grid(True, alpha=0.3)
    ax2.legend(fontsize=8)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    png_path = Path(png_path)
    png_path.parent.mkdir(parents=True, exist_ok=True)
    tmp = png_path.with_name(f".{png_path.name}.tmp.png")
    fig.savefig(tmp, dpi=120)
    plt.close(fig)
    tmp.replace(png_path)
    return png_path

