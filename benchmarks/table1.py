"""Print the paper's Table 1 (Surf1) beside this implementation's figures.

Run: ``.venv/bin/python benchmarks/table1.py [--frame xy]``. Also prints the basic
(uniform) method with an exact solve, which does not match the paper's Table 2 "basic"
columns (the paper stopped its iterative solver early; see docs/reproduction.md, whose
table is this script's ``--frame xy`` output: tests/test_docs.py compares them).
"""

from __future__ import annotations

import argparse

from flatten_core import FlattenOptions, Mesh, flatten

SURF1_X = [[0.3, 0.4, 1], [0.6, 0.5, 1], [0.2, 0.2, 0], [0.1, 0.6, 0], [0.4, 0.9, 0],
           [0.8, 0.7, 0], [0.7, 0.3, 0]]
SURF1_F = [[6, 5, 2], [6, 2, 7], [1, 5, 4], [1, 2, 5], [4, 3, 1], [3, 7, 1], [1, 7, 2]]
#: n_v -> (E_S, E_C) of Table 1 (proposed) and Table 2 (basic), as printed.
PAPER = {4: (0.8875, 0.7098, 0.8903, 0.6355), 6: (0.8183, 0.6337, 0.8425, 0.5678),
         8: (0.7570, 0.5825, 0.8212, 0.5462), 12: (0.6544, 0.5504, 0.7861, 0.5146),
         16: (0.5627, 0.5231, 0.7649, 0.5020), 32: (0.3312, 0.4664, 0.7637, 0.5122),
         64: (0.2038, 0.4202, 0.8247, 0.5676)}


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description="The paper's Table 1 (Surf1) beside ours.")
    p.add_argument("--frame", choices=("fitted", "xy"), action="append",
                   help="plane of the virtual circle (default: both)")
    frames = p.parse_args(argv).frame or ("fitted", "xy")
    mesh = Mesh.from_arrays(SURF1_X, SURF1_F, index_base=1)
    for frame in frames:
        print(f"\nSurf1, frame={frame}: paper vs ours (E_S, E_C)")
        print("| n_v | paper E_S | ours E_S | paper E_C | ours E_C | paper basic E_S | "
              "ours basic E_S | ours basic E_C |")
        print("|---:|---:|---:|---:|---:|---:|---:|---:|")
        for n_v, (es, ec, bes, _bec) in PAPER.items():
            common = dict(method="virtual_boundary", n_v=n_v, frame=frame, relax="none")
            ours = flatten(mesh, FlattenOptions(weights="inverse_distance", **common)).metrics
            basic = flatten(mesh, FlattenOptions(weights="uniform", **common)).metrics
            print(f"| {n_v} | {es:.4f} | {ours.area_error:.4f} | {ec:.4f} | "
                  f"{ours.shape_error:.4f} | {bes:.4f} | {basic.area_error:.4f} | "
                  f"{basic.shape_error:.4f} |")


if __name__ == "__main__":
    main()
