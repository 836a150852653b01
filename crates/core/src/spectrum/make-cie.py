#!/usr/bin/env python3
"""Writes cie.rs: the CIE tables the spectral mode integrates against.

The numbers are the CIE's published tables (CIE 015:2018): the 1931 2-degree standard
observer at 1 nm from 360 to 830 nm, illuminant D65 at 5 nm from 300 to 780 nm, and the
D-series basis functions S0, S1, S2 at 5 nm from 300 to 830 nm. They are read from the
`colour-science` package (pip install colour-science==0.4.7), which carries them as data;
nothing is computed here but the layout of the Rust file.

    python3 crates/core/src/spectrum/make-cie.py > crates/core/src/spectrum/cie.rs
"""
from colour.colorimetry.datasets.cmfs import DATA_CMFS_STANDARD_OBSERVER
from colour.colorimetry.datasets.illuminants.sds import DATA_ILLUMINANTS_CIE
from colour.colorimetry.datasets.illuminants.sds_d_illuminant_series import (
    DATA_BASIS_FUNCTIONS_CIE_ILLUMINANT_D_SERIES as BASIS,
)


def table(name, rows, per_line):
    out = [f"pub const {name}: [{rows[0][1]}; {len(rows[0][0])}] = ["]
    vals = rows[0][0]
    for k in range(0, len(vals), per_line):
        out.append("    " + " ".join(f"{v}," for v in vals[k : k + per_line]))
    out.append("];")
    return "\n".join(out)


cmf = DATA_CMFS_STANDARD_OBSERVER["CIE 1931 2 Degree Standard Observer"]
lams = list(range(360, 831))
assert all(l in cmf for l in lams)
d65 = DATA_ILLUMINANTS_CIE["D65"]
d65_lams = list(range(300, 781, 5))
basis_lams = list(range(300, 831, 5))

print("//! The CIE's tables, written by make-cie.py (see there for their source); do not edit.")
print("#![allow(clippy::excessive_precision, clippy::unreadable_literal)]")
print()
print("/// The first wavelength of [`CMF_1931`], nm; one row per nm to 830.")
print("pub const CMF_FIRST: u32 = 360;")
print("/// The CIE 1931 2-degree observer's x, y and z at each nm from 360 to 830.")
print(f"pub const CMF_1931: [[f64; 3]; {len(lams)}] = [")
for l in lams:
    x, y, z = cmf[l]
    print(f"    [{x:.9e}, {y:.9e}, {z:.9e}],")
print("];")
print()
print("/// Illuminant D65 (relative spectral power) every 5 nm from 300 to 780 nm.")
print(table("D65_5NM", [([f"{d65[l]:.6}" for l in d65_lams], "f64")], 8))
print()
for name in ("S0", "S1", "S2"):
    print(f"/// The D-series basis function {name} every 5 nm from 300 to 830 nm.")
    print(table(f"{name}_5NM", [([f"{BASIS[name][l]:.2f}" for l in basis_lams], "f64")], 10))
    print()
