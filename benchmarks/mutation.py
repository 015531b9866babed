"""Mutation testing of the code whose tests matter most (cosmic-ray, from the mutation
extra): the flip guard, the metrics, the size limits, the job store and runner, the error
table. Each target is a module, the functions in it to mutate, and the tests that must
catch a change there.

    .venv/bin/pip install -e '.[mutation]'
    .venv/bin/python benchmarks/mutation.py                 # every target, once
    .venv/bin/python benchmarks/mutation.py --only jobs     # one of them

The work happens in a copy of the repository (cosmic-ray edits the files it mutates), so
the working tree is never touched. Operators are cut to one natural alternative each
(``+`` to ``-``, ``*`` to ``/``, ``<`` to ``<=`` ...): the ten replacements cosmic-ray makes
of every arithmetic operator mostly repeat each other, and the whole set would take hours
on two cores. Prints, per target, killed / survived / timed out, and the survivors' diffs.
"""

from __future__ import annotations

import argparse
import json
import re
import shutil
import sqlite3
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PYTEST = f"{sys.executable} -m pytest -x -q -p no:cacheprovider -p no:randomly"

#: name: (module, functions to mutate or None for all, tests)
TARGETS: dict[str, tuple[str, tuple[str, ...] | None, str]] = {
    "flip_guard": ("flatten_core/release/flip_guard.py",
                   ("max_flip_free_step", "first_root", "boundary_self_overlaps",
                    "area_coefficients", "_segments_cross", "edge_vectors", "_cross"),
                   "tests/core/test_flip_guard.py "
                   "tests/core/test_release.py::test_max_flip_free_step_is_the_first_root "
                   "tests/core/test_release.py::test_boundary_self_overlaps_detects_a_crossing"),
    "metrics": ("flatten_core/metrics.py", None, "tests/core/test_metrics.py"),
    "limits": ("service/limits.py", None, "tests/service/test_limits_edges.py -k body"),
    "work_limits": ("service/work.py", ("check",),
                    "tests/service/test_limits_edges.py::test_mesh_limits_at_and_past_the_edge"),
    "errors": ("service/errors.py", ("status_of", "_title", "error_from_parts",
                                     "code_for_field_errors", "problem_body", "_respond"),
               "tests/service/test_errors.py"),
    "jobs": ("service/jobs.py", ("storage_errors", "write_atomic", "_write_atomic", "create",
                                 "claim", "renew", "_finish", "succeed", "fail", "cancel",
                                 "delete", "release", "cancel_requested", "requeue_orphans",
                                 "expire"),
             "tests/service/test_jobs_store.py tests/service/test_faults.py -k "
             "'not through_the_app and not busy_store'"),
    "job_runner": ("service/job_runner.py", ("_claim_loop", "_run_recorded", "_run",
                                             "_store_result", "_tick", "close", "start"),
                   "tests/service/test_job_runner.py"),
}

#: Operators kept: each binary operator to its natural alternative, and every operator
#: that is not a binary-operator replacement (comparisons, booleans, numbers, unary
#: operators, break/continue, exception handlers, loops...).
_KEPT_BINARY = {"Add_Sub", "Sub_Add", "Mul_Div", "Div_Mul", "Pow_Mul", "FloorDiv_Div",
                "Mod_FloorDiv", "BitAnd_BitOr", "BitOr_BitAnd", "RShift_LShift",
                "LShift_RShift"}
_COMPARISON = {"Lt": "LtE", "LtE": "Lt", "Gt": "GtE", "GtE": "Gt", "Eq": "NotEq",
               "NotEq": "Eq", "Is": "IsNot", "IsNot": "Is", "In": "NotIn", "NotIn": "In"}


def _kept(operator: str) -> bool:
    name = operator.split("/", 1)[1]
    if name.startswith("ReplaceBinaryOperator_"):
        return name.removeprefix("ReplaceBinaryOperator_") in _KEPT_BINARY
    if name.startswith("ReplaceComparisonOperator_"):
        a, b = name.removeprefix("ReplaceComparisonOperator_").split("_")
        return _COMPARISON.get(a) == b
    return True


def copy_repo(dest: Path) -> None:
    files = subprocess.run(["git", "ls-files", "--cached", "--others", "--exclude-standard",
                            "-z"], cwd=ROOT, capture_output=True, check=True).stdout
    for name in filter(None, files.decode().split("\0")):
        src = ROOT / name
        if src.is_file():
            (dest / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dest / name)


def run_target(name: str, work: Path, timeout: float) -> dict:
    module, functions, tests = TARGETS[name]
    config = work / f"{name}.toml"
    session = work / f"{name}.sqlite"
    config.write_text(
        "[cosmic-ray]\n"
        f'module-path = "{module}"\n'
        f"timeout = {timeout}\n"
        "excluded-modules = []\n"
        f"test-command = {json.dumps(PYTEST + ' ' + tests)}\n"
        "[cosmic-ray.distributor]\n"
        'name = "local"\n')
    cosmic = str(Path(sys.executable).parent / "cosmic-ray")
    subprocess.run([cosmic, "init", str(config), str(session)], cwd=work / "repo",
                   check=True)
    db = sqlite3.connect(session)
    specs = db.execute("SELECT job_id, operator_name, definition_name FROM mutation_specs")
    drop = [job for job, op, where in specs
            if not _kept(op) or (functions is not None and where not in functions)]
    db.executemany("DELETE FROM mutation_specs WHERE job_id = ?", [(j,) for j in drop])
    db.executemany("DELETE FROM work_items WHERE job_id = ?", [(j,) for j in drop])
    db.commit()
    total = db.execute("SELECT COUNT(*) FROM work_items").fetchone()[0]
    db.close()
    print(f"{name}: {total} mutants of {module}", flush=True)
    subprocess.run([cosmic, "exec", str(config), str(session)], cwd=work / "repo",
                   check=True)
    db = sqlite3.connect(session)
    rows = db.execute(
        "SELECT r.test_outcome, r.worker_outcome, s.definition_name, s.start_pos_row, "
        "s.operator_name, r.diff FROM work_results r JOIN mutation_specs s "
        "USING (job_id)").fetchall()
    db.close()
    outcome = {"killed": 0, "survived": 0, "incompetent": 0, "timeout": 0}
    survivors = []
    for test_outcome, worker_outcome, where, row, op, diff in rows:
        test_outcome, worker_outcome = str(test_outcome).lower(), str(worker_outcome).lower()
        if worker_outcome == "timeout":
            outcome["timeout"] += 1  # an endless loop: caught, counted as killed below
        elif test_outcome == "survived":
            outcome["survived"] += 1
            survivors.append({"function": where, "line": row, "operator": op,
                              "diff": re.sub(r"^(---|\+\+\+).*\n", "", diff or "",
                                             flags=re.M)})
        elif test_outcome == "incompetent":
            outcome["incompetent"] += 1
        else:
            outcome["killed"] += 1
    judged = outcome["killed"] + outcome["timeout"] + outcome["survived"]
    score = (outcome["killed"] + outcome["timeout"]) / judged if judged else None
    return {"target": name, "module": module, "functions": functions, "tests": tests,
            "mutants": total, **outcome, "score": score, "survivors": survivors}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--only", action="append", choices=sorted(TARGETS))
    parser.add_argument("--timeout", type=float, default=120.0,
                        help="seconds per mutant's test run")
    parser.add_argument("--json", type=Path, help="write the results here")
    args = parser.parse_args()
    work = Path(tempfile.mkdtemp(prefix="mutation-"))
    copy_repo(work / "repo")
    results = []
    try:
        for name in args.only or list(TARGETS):
            results.append(run_target(name, work, args.timeout))
            r = results[-1]
            print(f"{name}: {r['mutants']} mutants, {r['killed']} killed, {r['timeout']} "
                  f"timed out, {r['survived']} survived, {r['incompetent']} incompetent; "
                  f"score {r['score']}", flush=True)
            for s in r["survivors"]:
                print(f"  survived: {s['function']} line {s['line']} {s['operator']}\n"
                      f"{s['diff']}", flush=True)
            if args.json:
                args.json.write_text(json.dumps(results, indent=1) + "\n")
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
