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
import ast
import json
import re
import shutil
import sqlite3
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: The schemathesis plugin is left out: none of these tests uses it, and its import is a
#: third of a small test file's CPU time.
PYTEST = (f"{sys.executable} -m pytest -x -q -p no:cacheprovider -p no:randomly "
          "-p no:schemathesis")

#: name: (module, functions to mutate or None for all, tests, lines): a mutant is kept when
#: it lies in one of the functions, or on a line of the module that ``lines`` (a regular
#: expression) matches.
TARGETS: dict[str, tuple[str, tuple[str, ...] | None, str, str | None]] = {
    # the whole module: the step bound, and the boundary tests of one or several loops
    "flip_guard": ("flatten_core/release/flip_guard.py", None,
                   "tests/core/test_flip_guard.py "
                   "tests/core/test_release.py::test_max_flip_free_step_is_the_first_root "
                   "tests/core/test_release.py::test_boundary_self_overlaps_detects_a_crossing "
                   + " ".join(f"tests/core/test_holes.py::test_{name}" for name in (
                       "boundary_self_overlaps_sees_a_hole_crossing_the_outline",
                       "boundary_self_overlaps_agrees_with_every_pair",
                       "overlap_guard_never_admits_a_crossing",
                       "overlap_guard_holds_a_disks_outline",
                       "overlap_guard_holds_nothing_it_cannot_keep")), None),
    "metrics": ("flatten_core/metrics.py", None, "tests/core/test_metrics.py", None),
    "body_limit": ("service/limits.py", None, "tests/service/test_limits_edges.py -k body",
                   None),
    # SizeLimits.check, and every line of the readers that checks a count against it
    "size_limits": ("flatten_core/mesh/readers.py", ("check",),
                    "tests/core/test_limits.py tests/service/test_limits_edges.py"
                    "::test_mesh_limits_at_and_past_the_edge", r"limits\.check\("),
    "inflate": ("flatten_core/mesh/io.py", ("inflate",),
                "tests/core/test_limits.py", r"limits\.|max_bytes"),
    "work_limits": ("service/work.py", ("limits_of", "_count", "_sized", "_parse_json"),
                    "tests/service/test_limits.py tests/service/test_limits_edges.py -k "
                    "'json or absurd or overflowing or mesh_limits'", None),
    "errors": ("service/errors.py", ("status_of", "_title", "error_from_parts",
                                     "code_for_field_errors", "problem_body", "_respond"),
               "tests/service/test_errors.py", None),
    "jobs": ("service/jobs.py", ("storage_errors", "write_atomic", "_write_atomic", "create",
                                 "claim", "renew", "_finish", "succeed", "fail", "cancel",
                                 "delete", "release", "cancel_requested", "requeue_orphans",
                                 "expire"),
             "tests/service/test_jobs_store.py tests/service/test_faults.py -k "
             "'not through_the_app and not busy_store'", None),
    "job_runner": ("service/job_runner.py", ("_claim_loop", "_run_recorded", "_run",
                                             "_store_result", "_tick", "close", "start",
                                             "cancel_now"),
                   "tests/service/test_job_runner.py", None),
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


def annotation_spans(source: str) -> list[tuple[tuple[int, int], tuple[int, int]]]:
    """``((row, col), (end_row, end_col))`` of every annotation in ``source`` (rows from 1,
    columns from 0). The modules start with ``from __future__ import annotations``: an
    annotation is never evaluated, so a mutant inside one (``int & None``) is equivalent
    by construction and is not run."""
    spans = []
    for node in ast.walk(ast.parse(source)):
        notes = []
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            notes.append(node.returns)
        elif isinstance(node, ast.arg):
            notes.append(node.annotation)
        elif isinstance(node, ast.AnnAssign):
            notes.append(node.annotation)
        spans += [((n.lineno, n.col_offset), (n.end_lineno, n.end_col_offset))
                  for n in notes if n is not None]
    return spans


def _in_annotation(row: int, col: int, spans: list) -> bool:
    return any(start <= (row, col) < end for start, end in spans)


def _chosen(where: str, line: str, functions: tuple[str, ...] | None,
            lines: str | None) -> bool:
    """Whether a mutant in function ``where``, on source ``line``, is part of a target."""
    if functions is None and lines is None:
        return True
    return ((functions is not None and where in functions)
            or (lines is not None and re.search(lines, line) is not None))


def copy_repo(dest: Path) -> None:
    files = subprocess.run(["git", "ls-files", "--cached", "--others", "--exclude-standard",
                            "-z"], cwd=ROOT, capture_output=True, check=True).stdout
    for name in filter(None, files.decode().split("\0")):
        src = ROOT / name
        if src.is_file():
            (dest / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dest / name)


def run_target(name: str, work: Path, timeout: float) -> dict:
    module, functions, tests, lines = TARGETS[name]
    text = (work / "repo" / module).read_text()
    source, notes = text.splitlines(), annotation_spans(text)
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
    specs = db.execute("SELECT job_id, operator_name, definition_name, start_pos_row, "
                       "start_pos_col FROM mutation_specs")
    drop = [job for job, op, where, row, col in specs
            if not _kept(op) or not _chosen(where, source[row - 1], functions, lines)
            or _in_annotation(row, col, notes)]
    db.executemany("DELETE FROM mutation_specs WHERE job_id = ?", [(j,) for j in drop])
    db.executemany("DELETE FROM work_items WHERE job_id = ?", [(j,) for j in drop])
    db.commit()
    total = db.execute("SELECT COUNT(*) FROM work_items").fetchone()[0]
    db.close()
    print(f"{name}: {total} mutants of {module}", flush=True)
    subprocess.run([cosmic, "exec", str(config), str(session)], cwd=work / "repo",
                   check=True)
    return summarise(name, session)


def summarise(name: str, session: Path) -> dict:
    """Killed / survived / timed out of a cosmic-ray session (finished or not: the mutants
    not run yet are counted as ``pending``), and the survivors' diffs."""
    module, functions, tests, _ = TARGETS[name]
    db = sqlite3.connect(session)
    total = db.execute("SELECT COUNT(*) FROM mutation_specs").fetchone()[0]
    rows = db.execute(
        "SELECT r.test_outcome, r.worker_outcome, s.definition_name, s.start_pos_row, "
        "s.start_pos_col, s.operator_name, r.diff FROM work_results r JOIN mutation_specs s "
        "USING (job_id)").fetchall()
    db.close()
    outcome = {"killed": 0, "survived": 0, "incompetent": 0, "timeout": 0}
    survivors = []
    for test_outcome, worker_outcome, where, row, col, op, diff in rows:
        test_outcome, worker_outcome = str(test_outcome).lower(), str(worker_outcome).lower()
        if worker_outcome == "timeout":
            outcome["timeout"] += 1  # an endless loop: caught, counted as killed below
        elif test_outcome == "survived":
            outcome["survived"] += 1
            survivors.append({"function": where, "line": row, "column": col, "operator": op,
                              "diff": re.sub(r"^(---|\+\+\+).*\n", "", diff or "",
                                             flags=re.M)})
        elif test_outcome == "incompetent":
            outcome["incompetent"] += 1
        else:
            outcome["killed"] += 1
    judged = outcome["killed"] + outcome["timeout"] + outcome["survived"]
    score = (outcome["killed"] + outcome["timeout"]) / judged if judged else None
    return {"target": name, "module": module, "functions": functions, "tests": tests,
            "mutants": total, "pending": total - len(rows), **outcome, "score": score,
            "survivors": survivors}


def recheck(results: list[dict], work: Path, timeout: float) -> None:
    """Put each survivor of ``results`` back into a copy of the repository, one at a time,
    and run its target's tests as they are now. Sets ``recheck`` on each: ``killed``,
    ``survives``, ``annotation`` (not run: see :func:`annotation_spans`) or ``gone`` (its
    patch no longer applies: the code it changed was rewritten)."""
    repo = work / "repo"
    for r in results:
        module, _, tests, _ = TARGETS[r["target"]]
        original = (repo / module).read_bytes()
        notes = annotation_spans(original.decode())
        baseline = subprocess.run(f"{PYTEST} {tests}", shell=True, cwd=repo,
                                  capture_output=True, timeout=timeout)
        if baseline.returncode != 0:  # a failure would pass for a kill: nothing is judged
            print(f"{r['target']}: its tests fail without a mutant; not rechecked",
                  flush=True)
            continue
        for s in r["survivors"]:
            if _in_annotation(s["line"], s.get("column", -1), notes):
                s["recheck"] = "annotation"
                continue
            patched = subprocess.run(["patch", "--quiet", "--force", str(repo / module)],
                                     input=s["diff"].encode(), capture_output=True)
            if patched.returncode != 0:
                s["recheck"] = "gone"
            else:
                try:
                    run = subprocess.run(f"{PYTEST} {tests}", shell=True, cwd=repo,
                                         capture_output=True, timeout=timeout)
                    s["recheck"] = "killed" if run.returncode != 0 else "survives"
                except subprocess.TimeoutExpired:
                    s["recheck"] = "killed"
            (repo / module).write_bytes(original)
            print(f"{r['target']}: {s['function']} line {s['line']} {s['operator']}: "
                  f"{s['recheck']}", flush=True)


def _print(r: dict) -> None:
    print(f"{r['target']}: {r['mutants']} mutants, {r['killed']} killed, {r['timeout']} "
          f"timed out, {r['survived']} survived, {r['incompetent']} incompetent, "
          f"{r['pending']} not run; score {r['score']}", flush=True)
    for s in r["survivors"]:
        print(f"  survived: {s['function']} line {s['line']} {s['operator']}\n"
              f"{s['diff']}", flush=True)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--only", action="append", choices=sorted(TARGETS))
    parser.add_argument("--timeout", type=float, default=120.0,
                        help="seconds per mutant's test run")
    parser.add_argument("--json", type=Path, help="write the results here")
    parser.add_argument("--summarise", type=Path, metavar="SESSION",
                        help="only summarise this cosmic-ray session of the one --only "
                        "target (a run still going, or stopped)")
    parser.add_argument("--recheck", type=Path, metavar="RESULTS",
                        help="re-run the survivors of this --json file against the tests "
                        "as they are now (writes them back with killed_since)")
    args = parser.parse_args()
    if args.summarise:
        results = [summarise(args.only[0], args.summarise)]
        if args.json:
            args.json.write_text(json.dumps(results, indent=1) + "\n")
        _print(results[0])
        return 0
    work = Path(tempfile.mkdtemp(prefix="mutation-"))
    copy_repo(work / "repo")
    try:
        if args.recheck:
            results = json.loads(args.recheck.read_text())
            recheck(results, work, args.timeout)
            args.recheck.write_text(json.dumps(results, indent=1) + "\n")
            return 0
        results = []
        for name in args.only or list(TARGETS):
            results.append(run_target(name, work, args.timeout))
            _print(results[-1])
            if args.json:
                args.json.write_text(json.dumps(results, indent=1) + "\n")
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
