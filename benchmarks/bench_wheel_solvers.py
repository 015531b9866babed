"""Which sparse Cholesky a plain ``pip install`` should get: the solvers that install from
wheels alone, on the system the default pipeline solves.

Run ``.venv/bin/python benchmarks/bench_wheel_solvers.py [--side 1000] [--repeats 3]``.
Each solver runs in its own process, on one thread (the service workers' setting:
``service.executor.worker_environ(1)``), and factorises the virtual-boundary system
``L_II`` of the height field (``--side`` squared vertices, 1M by default) then solves it
for both coordinates; the figure is the median of ``--repeats`` runs after a warm-up.
The systems are built as ``benchmarks/bench_speed.py`` builds them.

Solvers (each skipped when its package is missing):

sksparse_minimal   ``Factorization(backend="sksparse_minimal")``: the sksparse-minimal wheel
cvxopt             ``Factorization(backend="cvxopt")``: CHOLMOD in cvxopt's wheel, ordered
                   by :func:`flatten_core.solve.nested_dissection` (what the pipeline does)
cvxopt_amd         cvxopt's CHOLMOD with its own AMD ordering
pypardiso          MKL PARDISO through pypardiso (factorise, then solve)
superlu            ``Factorization(backend="superlu")``: scipy, always there
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(ROOT))

from meshes import height_field  # noqa: E402

SOLVERS = ("sksparse_minimal", "cvxopt", "cvxopt_amd", "pypardiso", "superlu")


def _system(side: int):
    from bench_speed import _system as build

    return build(*height_field(side))


def _run(name: str, a, rhs, points) -> tuple[float, float]:
    """(factorise seconds, solve seconds) of one run; raises on a wrong solution."""
    t0 = time.perf_counter()
    if name == "pypardiso":
        import pypardiso

        solver = pypardiso.PyPardisoSolver(mtype=2)  # real symmetric positive definite
        upper = a.tocsr()  # PARDISO reads the upper triangle of a CSR matrix
        solver.factorize(upper)
        t1 = time.perf_counter()
        x = solver.solve(upper, rhs)
    elif name == "cvxopt_amd":
        import scipy.sparse as sp
        from cvxopt import cholmod, matrix, spmatrix

        low = sp.tril(a).tocoo()
        s = spmatrix(matrix(low.data), matrix(low.row.astype(np.int64)),
                     matrix(low.col.astype(np.int64)), a.shape)
        factor = cholmod.symbolic(s)
        cholmod.numeric(s, factor)
        t1 = time.perf_counter()
        b = matrix(rhs)
        cholmod.solve(factor, b)
        x = np.array(b)
    else:
        from flatten_core.solve import Factorization

        fac = Factorization(a, symmetric=True, backend=name, points=points)
        t1 = time.perf_counter()
        x = fac.solve(rhs)
    t2 = time.perf_counter()
    residual = float(np.linalg.norm(rhs - a @ x) / np.linalg.norm(rhs))
    if not residual < 1e-8:
        raise RuntimeError(f"{name}: relative residual {residual:.2e}")
    return t1 - t0, t2 - t1


def _child(name: str, side: int, repeats: int) -> dict:
    a, rhs, points = _system(side)
    _run(name, *_system(12))  # warm-up: imports and library loads off the clock
    runs = [_run(name, a, rhs, points) for _ in range(repeats)]
    total = [f + s for f, s in runs]
    k = int(np.argsort(total)[len(total) // 2])
    return {"solver": name, "n": a.shape[0], "factor_s": runs[k][0], "solve_s": runs[k][1],
            "total_s": total[k], "all_s": total,
            "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}


def _installed(name: str) -> bool:
    import importlib.util

    module = {"sksparse_minimal": "sksparse_minimal", "cvxopt": "cvxopt",
              "cvxopt_amd": "cvxopt", "pypardiso": "pypardiso", "superlu": "scipy"}[name]
    return importlib.util.find_spec(module) is not None


def measure(side: int, repeats: int, solvers: tuple[str, ...] = SOLVERS,
            default_threads: bool = False, log=None) -> list[dict]:
    """One row per installed solver (see :func:`_child`), each from its own process."""
    from service.executor import worker_environ

    env = dict(os.environ) if default_threads else {**os.environ, **worker_environ(1)}
    rows = []
    for name in solvers:
        if not _installed(name):
            print(f"{name}: not installed, skipped", file=sys.stderr)
            continue
        proc = subprocess.run([sys.executable, __file__, "--child", name, "--side",
                               str(side), "--repeats", str(repeats)],
                              capture_output=True, text=True, env=env, cwd=str(ROOT))
        if proc.returncode:
            print(f"{name}: failed: {proc.stderr.strip().splitlines()[-1:]}", file=sys.stderr)
            continue
        rows.append(json.loads(proc.stdout.strip().splitlines()[-1]))
        if log is not None:
            log(rows[-1])
    return rows


def describe(r: dict) -> str:
    """One printed line of a :func:`measure` row."""
    return (f"{r['solver']:17s} n={r['n']}  factorise {r['factor_s']:.2f} s  2 solves "
            f"{r['solve_s']:.2f} s  total {r['total_s']:.2f} s "
            f"(runs {', '.join(f'{t:.2f}' for t in r['all_s'])})  "
            f"peak RSS {r['peak_rss_mb']:.0f} MB")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--side", type=int, default=1000, help="height field grid side")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--solvers", default=",".join(SOLVERS))
    p.add_argument("--default-threads", action="store_true",
                   help="leave the numeric libraries their default threads")
    p.add_argument("--child", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.child:
        print(json.dumps(_child(args.child, args.side, args.repeats)))
        return 0
    measure(args.side, args.repeats, tuple(args.solvers.split(",")), args.default_threads,
            log=lambda r: print(describe(r), flush=True))
    return 0


if __name__ == "__main__":
    sys.exit(main())
