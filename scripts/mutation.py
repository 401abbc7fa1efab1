#!/usr/bin/env python
"""Mutation testing of the core modules with cosmic-ray (run on purpose: 3-4 hours on two cores).

    .venv/bin/pip install -e '.[mutation]'
    .venv/bin/python scripts/mutation.py [--modules metrics,planner] [--tests-from REV] [--out FILE]

For each target below, cosmic-ray plants one mutation at a time into a scratch copy of the working tree
(``--workdir``, so the checkout is never touched) and runs that target's tests (``pytest -x``, fastest
files first); a mutant is killed when they fail or time out. Targets with a function list only count
mutants inside those functions (the agent's switch and fusion, the runner's seeding and resume); the
others are whole modules. ``--tests-from REV`` runs the tests of another commit against today's code
(the "before" column of a report).

The report (Markdown, ``--out``) gives the kill rate per target and every surviving mutant with its
diff, marked with the explanation from ``scripts/mutation_equivalent.toml`` when it is a known
equivalent mutant (one no test can tell apart from the original), or UNEXPLAINED.

cosmic-ray was chosen over mutmut after trying both on ``ans_debit/runs/metrics.py`` (2026-12): cosmic-ray
ran its 471 mutants in 4 min 46 s with a per-module test command; mutmut 3.8 first runs the whole suite
to map tests to functions (7 min 22 s here, failing on the lint test that reads its ``mutants/`` copy),
then stalled generating mutants for the package.
"""

from __future__ import annotations

import argparse
import json
import shlex
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import tomllib

ROOT = Path(__file__).resolve().parents[1]
COSMIC_RAY = str(Path(sys.executable).with_name("cosmic-ray"))


@dataclass(frozen=True)
class Target:
    module: str
    tests: tuple[str, ...]
    functions: tuple[str, ...] | None = None
    k: str | None = None


TARGETS = {
    "metrics": Target("ans_debit/runs/metrics.py", ("tests/test_metrics.py",)),
    "labels": Target("ans_debit/sim/labels.py", ("tests/test_references.py", "tests/test_labels.py")),
    "frames": Target(
        "mapping/frames.py",
        ("tests/test_frames.py", "tests/test_references.py", "tests/test_motion.py", "tests/test_mapping.py"),
    ),
    "projection": Target("mapping/projection.py", ("tests/test_references.py", "tests/test_mapping.py")),
    "global_map": Target(
        "mapping/global_map.py", ("tests/test_references.py", "tests/test_mapping.py", "tests/test_switch.py")
    ),
    "planner": Target(
        "planning/fmm.py", ("tests/test_planner_unit.py", "tests/test_planning.py", "tests/test_switch.py")
    ),
    "switch": Target(
        "ans_debit/agent/navigator.py",
        ("tests/test_switch.py", "tests/test_agent.py"),
        functions=("goal_point_from_t", "_switch", "_seek", "_goal_cells"),
    ),
    "seeding_resume": Target(
        "ans_debit/runs/runner.py",
        ("tests/test_resume_unit.py", "tests/test_rundir.py"),
        functions=("episode_seed", "_execution_order", "_check_config_file", "_prepare", "_is_empty"),
        k="resume or seed or deterministic or order or prepare or config",
    ),
    "records": Target("ans_debit/base/rundir.py", ("tests/test_resume_unit.py",), functions=("read_records",)),
}


def sh(cmd: list[str], cwd: Path, **kw) -> subprocess.CompletedProcess:
    return subprocess.run(cmd, cwd=cwd, text=True, capture_output=True, **kw)


def scratch_copy(workdir: Path, tests_from: str | None) -> None:
    """The working tree's tracked and untracked (not ignored) files, copied into ``workdir``."""
    if workdir.exists():
        subprocess.run(["rm", "-rf", str(workdir)], check=True)
    workdir.mkdir(parents=True)
    files = sh(["git", "ls-files", "-co", "--exclude-standard"], ROOT).stdout.split()
    tar = subprocess.Popen(["tar", "-cf", "-", *files], cwd=ROOT, stdout=subprocess.PIPE)
    subprocess.run(["tar", "-xf", "-"], cwd=workdir, stdin=tar.stdout, check=True)
    tar.wait()
    if tests_from:
        (workdir / "BEFORE").write_text(f"tests from {tests_from}\n")
        subprocess.run(["rm", "-rf", str(workdir / "tests")], check=True)
        arch = subprocess.Popen(["git", "archive", tests_from, "tests"], cwd=ROOT, stdout=subprocess.PIPE)
        subprocess.run(["tar", "-xf", "-"], cwd=workdir, stdin=arch.stdout, check=True)
        arch.wait()


def test_files(t: Target, workdir: Path) -> list[str]:
    return [f for f in t.tests if (workdir / f).exists()]


def empty_result(name: str, t: Target, workdir: Path) -> dict:
    return {
        "name": name,
        "module": t.module,
        "tests": test_files(t, workdir),
        "mutants": 0,
        "killed": 0,
        "survivors": [],
    }


def test_command(t: Target, workdir: Path) -> list[str]:
    """One pytest run per test file, fastest first, each only if the one before passed: most mutants die
    in the first file, before the later files' heavier imports (the renderer, the agent) are paid for."""
    stages = [
        shlex.join(
            [
                sys.executable,
                "-m",
                "pytest",
                "-x",
                "-q",
                "-p",
                "no:cacheprovider",
                "-n",
                "0",
                f,
                *(["-k", t.k] if t.k else []),
            ]
        )
        for f in test_files(t, workdir)
    ]
    return ["bash", "-c", " && ".join(stages)]


def load_notes() -> list[dict]:
    notes_path = ROOT / "scripts" / "mutation_equivalent.toml"
    return tomllib.loads(notes_path.read_text()).get("equivalent", []) if notes_path.exists() else []


def reuse_session(name: str, t: Target, old: Path, session: Path, keep_explained: bool = False) -> int | None:
    """Copy ``old``'s finished session for this target, keeping its kills and dropping every other result
    (with ``keep_explained``, survivors explained as equivalent are kept too).

    Only when the module in ``old`` is byte-identical to today's (so the mutants are the same ones):
    the dropped ones are then re-run against today's tests. Returns how many are to be re-run, or None.
    """
    import shutil
    import sqlite3

    src = old / f"cr-{name}.sqlite"
    if not src.exists() or not (old / t.module).exists():
        return None
    if (old / t.module).read_bytes() != (ROOT / t.module).read_bytes():
        return None
    shutil.copy(src, session)
    con = sqlite3.connect(session)
    notes = load_notes() if keep_explained else []
    with con:
        rows = con.execute(
            "SELECT r.job_id, r.diff, m.operator_name, m.definition_name FROM work_results r JOIN mutation_specs m "
            "ON r.job_id = m.job_id WHERE r.worker_outcome != 'SKIPPED' AND r.test_outcome != 'KILLED'"
        ).fetchall()
        drop = [
            job
            for job, diff, op, fn in rows
            if not (keep_explained and explain({"diff": diff or "", "operator": op, "function": fn}, t.module, notes))
        ]
        con.executemany("DELETE FROM work_results WHERE job_id = ?", [(j,) for j in drop])
    con.close()
    return len(drop)


def run_target(
    name: str, t: Target, workdir: Path, progress, reuse: list[Path] | None = None, keep_explained: bool = False
) -> dict:
    from cosmic_ray.work_db import WorkDB, use_db
    from cosmic_ray.work_item import WorkerOutcome, WorkResult

    cmd = test_command(t, workdir)
    start = time.time()
    base = sh(cmd, workdir)
    base_s = time.time() - start
    if base.returncode != 0:
        progress(f"{name}: the tests fail before any mutation; skipped\n{base.stdout[-1500:]}")
        return {**empty_result(name, t, workdir), "error": "the tests fail on the unmutated code"}
    cfg = workdir / f"cr-{name}.toml"
    session = workdir / f"cr-{name}.sqlite"
    cfg.write_text(
        "[cosmic-ray]\n"
        f'module-path = "{t.module}"\n'
        f"timeout = {max(30.0, 4 * base_s + 10):.0f}\n"
        "excluded-modules = []\n"
        f"test-command = {json.dumps(shlex.join(cmd))}\n\n"
        '[cosmic-ray.distributor]\nname = "local"\n'
    )
    retest, source = None, None
    for old in reuse or []:
        retest, source = reuse_session(name, t, old, session, keep_explained), old
        if retest is not None:
            break
    if retest is not None:
        progress(f"{name}: kills kept from {source}; its {retest} other mutants re-run against today's tests")
    else:
        sh([COSMIC_RAY, "init", str(cfg), str(session)], workdir, check=True)
    skipped = 0
    with use_db(str(session), WorkDB.Mode.open) as db:
        for item in list(db.work_items):
            m = item.mutations[0]
            if t.functions is not None and m.definition_name not in t.functions:
                db.set_result(item.job_id, WorkResult(worker_outcome=WorkerOutcome.SKIPPED))
                skipped += 1
        total = db.num_work_items - skipped
    progress(f"{name}: {total} mutants ({skipped} outside the target functions), tests take {base_s:.1f} s")
    t0 = time.time()
    sh([COSMIC_RAY, "exec", str(cfg), str(session)], workdir)
    out = collect(name, t, workdir, session)
    if retest is not None:
        out["retested"] = retest
        out["retested_unexplained_only"] = keep_explained
    out["seconds"] = round(time.time() - t0)
    out["command"] = " ".join(["scripts/mutation.py", *sys.argv[1:]])
    progress(f"{name}: {out['killed']}/{out['mutants']} killed in {out['seconds']} s")
    return out


def collect(name: str, t: Target, workdir: Path, session: Path) -> dict:
    """The results held in a session so far (also of a run that was stopped)."""
    from cosmic_ray.work_db import WorkDB, use_db
    from cosmic_ray.work_item import WorkerOutcome

    out = empty_result(name, t, workdir)
    with use_db(str(session), WorkDB.Mode.open) as db:
        for item, res in db.completed_work_items:
            if res.worker_outcome == WorkerOutcome.SKIPPED:
                continue
            out["mutants"] += 1
            if res.is_killed:
                out["killed"] += 1
            else:
                m = item.mutations[0]
                out["survivors"].append(
                    {
                        "operator": m.operator_name,
                        "line": m.start_pos[0],
                        "function": m.definition_name,
                        "diff": res.diff or "",
                    }
                )
        skipped = sum(r.worker_outcome == WorkerOutcome.SKIPPED for _, r in db.completed_work_items)
        out["in_target"] = db.num_work_items - skipped
    return out


def explain(survivor: dict, module: str, notes: list[dict]) -> str | None:
    added = [ln[1:].strip() for ln in survivor["diff"].splitlines() if ln.startswith("+") and not ln.startswith("+++")]
    for n in notes:
        if n["module"] == module and any(n["match"] in a for a in added):
            if "operator" in n and n["operator"] not in survivor["operator"]:
                continue
            if "function" in n and n["function"] != survivor.get("function"):
                continue
            return n["reason"]
    return None


def session_counts(session: Path) -> tuple[int, int, int]:
    """(killed, tested, in the target) of a cosmic-ray session, skipped mutants left out."""
    import sqlite3

    con = sqlite3.connect(session)
    total, skipped = (
        con.execute("SELECT COUNT(*) FROM work_items").fetchone()[0],
        con.execute("SELECT COUNT(*) FROM work_results WHERE worker_outcome = 'SKIPPED'").fetchone()[0],
    )
    tested, killed = con.execute(
        "SELECT COUNT(*), SUM(test_outcome = 'KILLED') FROM work_results WHERE worker_outcome != 'SKIPPED'"
    ).fetchone()
    con.close()
    return int(killed or 0), int(tested), int(total - skipped)


def before_cell(name: str, before: Path | None) -> str:
    session = before / f"cr-{name}.sqlite" if before else None
    if session is None or not session.exists():
        return "not run"
    killed, tested, total = session_counts(session)
    if tested == 0:
        return "not run"
    part = "" if tested == total else f" ({tested} of {total} run)"
    return f"{killed}/{tested} = {killed / tested:.1%}{part}"


def report(results: list[dict], label: str, before: Path | None = None, before_label: str = "") -> str:
    notes = load_notes()
    lines = [
        f"# Mutation testing ({label})",
        "",
        "| target | module | mutants | killed | kill rate | survivors explained as equivalent | unexplained |"
        + (f" before ({before_label}) |" if before else ""),
        "|---|---|---|---|---|---|---|" + ("---|" if before else ""),
    ]
    details = []
    for r in results:
        expl = [(s, explain(s, r["module"], notes)) for s in r["survivors"]]
        n_eq = sum(e is not None for _, e in expl)
        rate = r["killed"] / r["mutants"] if r["mutants"] else float("nan")
        which = "unexplained survivors" if r.get("retested_unexplained_only") else "survivors"
        note = f" ({which} of an earlier run re-tested: {r['retested']})" if r.get("retested") is not None else ""
        if r.get("in_target", r["mutants"]) > r["mutants"]:
            note += f" (stopped: {r['mutants']} of {r['in_target']} run)"
        lines.append(
            f"| {r['name']}{note} | `{r['module']}` | {r['mutants']} | {r['killed']} | {rate:.1%} | {n_eq} | "
            f"{len(expl) - n_eq} |" + (f" {before_cell(r['name'], before)} |" if before else "")
        )
        for s, e in expl:
            body = "\n".join(
                ln
                for ln in s["diff"].splitlines()
                if ln.startswith(("+", "-", "@@")) and not ln.startswith(("+++", "---"))
            )
            details.append(
                f"### {r['name']}: line {s['line']} in `{s['function']}`, {s['operator']}\n\n"
                f"{'Equivalent: ' + e if e else '**UNEXPLAINED**'}\n\n```diff\n{body}\n```\n"
            )
    tot_m = sum(r["mutants"] for r in results)
    tot_k = sum(r["killed"] for r in results)
    lines += [
        "",
        f"All targets: {tot_k}/{tot_m} killed ({tot_k / max(tot_m, 1):.1%}).",
        "",
        "A mutant is killed when its target's tests fail or time out on it. Survivors are listed below with "
        "their diff, and marked with the reason from `scripts/mutation_equivalent.toml` when they are "
        "equivalent mutants (no test can tell them from the original). A target marked 're-tested' kept "
        "the kills of an earlier run on the same module source and re-ran only that run's survivors "
        "(or only those not explained as equivalent) against today's tests.",
        "",
        "| target | tests | run by | seconds |",
        "|---|---|---|---|",
        *(
            f"| {r['name']} | {' '.join(r['tests'])} | `{r.get('command', 'scripts/mutation.py')}` | "
            f"{r.get('seconds', '')} |"
            for r in results
        ),
        "",
        "## Surviving mutants",
        "",
    ]
    return "\n".join(lines + details) + "\n"


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--modules", default=",".join(TARGETS), help=f"comma list of {', '.join(TARGETS)}")
    p.add_argument("--tests-from", default=None, help="run the tests of this git revision against today's code")
    p.add_argument("--workdir", default="/tmp/ans-debit-mutation")
    p.add_argument("--out", default=str(ROOT / "docs" / "mutation-report.md"))
    p.add_argument(
        "--results",
        default=None,
        help="keep each target's result as JSON in this folder and report every target found there "
        "(so targets can be rerun one at a time)",
    )
    p.add_argument(
        "--retest-survivors",
        default=None,
        metavar="OLD_WORKDIR[,...]",
        help="keep the kills of earlier runs' workdirs (the first holding the target) and re-run only their "
        "other mutants (targets whose module changed since are run whole)",
    )
    p.add_argument(
        "--before",
        default=None,
        metavar="OLD_WORKDIR",
        help="add a column with the kill rates of an earlier run's workdir (e.g. one run with --tests-from)",
    )
    p.add_argument(
        "--keep-explained",
        action="store_true",
        help="with --retest-survivors: re-run only the survivors not explained as equivalent",
    )
    p.add_argument("--report-only", action="store_true", help="write the report from --results without running")
    p.add_argument(
        "--collect",
        action="store_true",
        help="write --results from the sessions already in --workdir (say, of a run that was stopped), running nothing",
    )
    args = p.parse_args()
    names = [n.strip() for n in args.modules.split(",") if n.strip()]
    bad = [n for n in names if n not in TARGETS]
    if bad:
        p.error(f"unknown target {bad[0]}; choose from {', '.join(TARGETS)}")
    workdir = Path(args.workdir)
    if args.report_only and not args.results:
        p.error("--report-only needs --results DIR")
    if args.collect:
        if not args.results:
            p.error("--collect needs --results DIR")
        for n in names:
            session = workdir / f"cr-{n}.sqlite"
            if session.exists():
                r = collect(n, TARGETS[n], workdir, session)
                r["command"] = f"stopped; collected with scripts/mutation.py {' '.join(sys.argv[1:])}"
                Path(args.results).mkdir(parents=True, exist_ok=True)
                (Path(args.results) / f"{n}.json").write_text(json.dumps(r, indent=1))
        args.report_only = True
    if not args.report_only:
        scratch_copy(workdir, args.tests_from)
    results = []
    for n in [] if args.report_only else names:
        reuse = [Path(d) for d in args.retest_survivors.split(",")] if args.retest_survivors else None
        r = run_target(n, TARGETS[n], workdir, lambda s: print(s, flush=True), reuse, args.keep_explained)
        results.append(r)
        if args.results:
            Path(args.results).mkdir(parents=True, exist_ok=True)
            (Path(args.results) / f"{n}.json").write_text(json.dumps(r, indent=1))
    if args.results:  # every target kept there, in the order of TARGETS
        kept = {p.stem: json.loads(p.read_text()) for p in Path(args.results).glob("*.json")}
        results = [kept[n] for n in TARGETS if n in kept]
    label = f"tests from {args.tests_from}" if args.tests_from else "tests of the working tree"
    before = Path(args.before) if args.before else None
    before_label = ""
    if before and (before / "BEFORE").exists():
        before_label = (before / "BEFORE").read_text().strip()
    Path(args.out).write_text(report(results, label, before, before_label or "earlier run"))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
