"""Run every benchmark of this folder, each in its own process, and gather their figures into
one table: OUT/results.json (the machine, every figure, and per benchmark its status, time,
peak memory and, for a failure, the end of its output) and OUT/results.md (a markdown table).

Each bench_*.py runs our code and a baseline side by side and prints its own text (kept in
OUT/logs/NAME.log); here it runs at the size the docs quote (the table BENCHMARKS below), or
with --quick at tiny sizes: a smoke test that every benchmark still runs, whose figures mean
nothing. A benchmark that needs something absent (open3d, ray, spconv, the shared scans in
../shared/data, a GPU) records what it skipped and why; one that fails does not stop the rest,
and makes the exit status 1.

    .venv/bin/python benchmarks/run_all.py                # full sizes (tens of minutes)
    .venv/bin/python benchmarks/run_all.py --quick        # about a minute: benchmarks/quick/
    .venv/bin/python benchmarks/run_all.py --only eval voxelize
    .venv/bin/python benchmarks/run_all.py --update-docs  # and docs/results.md's speed table

benchmarks/results.json and results.md are the full run's, kept in git: docs/results.md's speed
table is generated from them (--update-docs, between its run_all markers). A quick run writes
to benchmarks/quick/ (ignored by git) unless --out says otherwise.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from record import Figure, machine

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
DOCS = REPO / "docs" / "results.md"
BEGIN, END = "<!-- run_all:begin -->", "<!-- run_all:end -->"
SCHEMA = 1
TAIL_CHARS = 3000


@dataclass(frozen=True)
class Benchmark:
    """One run of one script: its name in results.json, the sizes docs quote, the quick ones."""

    name: str
    script: str
    what: str
    full: tuple[str, ...] = ()
    quick: tuple[str, ...] = ("--quick",)


SHM = ("--dir", "/dev/shm") if Path("/dev/shm").is_dir() else ()
BENCHMARKS = (
    Benchmark("bench_synth", "bench_synth.py", "LiDAR and camera simulation vs open3d's cast"),
    Benchmark(
        "bench_ld_simulation",
        "bench_ld_simulation.py",
        "LD simulation vs a copy floor and plain numpy",
        ("--repeats", "200", "--rounds", "5"),
    ),
    Benchmark("bench_visibility", "bench_visibility.py", "visibility of 50 boxes vs plain numpy"),
    Benchmark("bench_eval", "bench_eval.py", "gsf-eval report on 9,000 frames vs shapely"),
    Benchmark(
        "bench_convert",
        "bench_convert.py",
        "MCAP conversion vs mcap's own read + decode",
        ("--mb", "300", "600", "1200", "--repeat", "3"),
    ),
    Benchmark(
        "bench_convert_scans",
        "bench_convert_scans.py",
        "AV2 and PCD conversion vs reading the files",
        ("--sweeps", "50", "--repeat", "3"),
    ),
    Benchmark(
        "bench_scale",
        "bench_scale.py",
        "simulate-lidar on 1 and 2 workers and on Ray",
        ("--logs", "4", "--frames", "30"),
    ),
    Benchmark(
        "bench_voxelize",
        "bench_voxelize.py",
        "numba voxelization vs spconv and a copy floor",
        ("--repeats", "200"),
    ),
    Benchmark("bench_raycast", "bench_raycast.py", "Raycast uplift vs dense grid_sample, forward"),
    Benchmark(
        "bench_raycast_backward",
        "bench_raycast.py",
        "the same, forward + backward",
        ("--backward",),
        ("--quick", "--backward"),
    ),
    Benchmark(
        "bench_train",
        "bench_train.py",
        "a training step vs the code before",
        (
            "--configs",
            "hd_lidar_tiny,hd_lidar_vision_tiny,stereo_cv_supervised_tiny,stereo_cv_unsupervised_tiny",
        ),
    ),
    Benchmark(
        "bench_cost_volume",
        "bench_cost_volume.py",
        "the stereo hour-glass vs the plain aggregation",
        ("--sizes", "tiny", "full"),
    ),
    Benchmark(
        "bench_startup",
        "bench_startup.py",
        "info, validate and report as commands vs their budgets",
        ("--repeats", "7"),
    ),
    Benchmark(
        "bench_integrity",
        "bench_integrity.py",
        "the store's integrity checks on vs off",
        (*SHM, "--repeats", "12"),
    ),
)


# ------------------------------------------------------------------------------------ running


def select(names: list[str] | None) -> list[Benchmark]:
    """The benchmarks --only names ("voxelize", "bench_voxelize" or "bench_voxelize.py")."""
    if not names:
        return list(BENCHMARKS)
    known = {b.name: b for b in BENCHMARKS}
    chosen = []
    for name in names:
        key = name.removesuffix(".py")
        key = key if key in known else f"bench_{key}"
        if key not in known:
            raise SystemExit(f"error: --only {name}: expected one of {', '.join(known)}")
        chosen.append(known[key])
    return chosen


def wait(child: subprocess.Popen[bytes], timeout: float) -> tuple[int | None, float]:
    """Exit status (None when killed at `timeout`) and peak RSS in MiB of the child, the
    largest process of its tree (wait4 reports the child's own usage, not all children's)."""
    deadline = time.monotonic() + timeout
    while True:
        pid, status, usage = os.wait4(child.pid, os.WNOHANG)
        if pid:
            child.returncode = os.waitstatus_to_exitcode(status)
            return child.returncode, usage.ru_maxrss / 1024
        if time.monotonic() > deadline:
            os.killpg(child.pid, signal.SIGKILL)  # its own session: its children go too
            _, _, usage = os.wait4(child.pid, 0)
            child.returncode = -signal.SIGKILL
            return None, usage.ru_maxrss / 1024
        time.sleep(0.1)


def run_one(
    bench: Benchmark, quick: bool, work: Path, logs: Path, timeout: float
) -> dict[str, Any]:
    """Run one benchmark in a process of its own; its entry of results.json."""
    figures_path = work / f"{bench.name}.json"
    log_path = logs / f"{bench.name}.log"
    args = list(bench.quick if quick else bench.full)
    command = [sys.executable, str(HERE / bench.script), *args, "--json", str(figures_path)]
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    start = time.perf_counter()
    with open(log_path, "wb") as log:
        # the scripts import their neighbours and name paths from the repository root
        child = subprocess.Popen(
            command, stdout=log, stderr=subprocess.STDOUT, cwd=REPO, env=env, start_new_session=True
        )
        returncode, peak = wait(child, timeout)
    seconds = time.perf_counter() - start
    recorded: dict[str, Any] = {}
    if figures_path.is_file():
        recorded = json.loads(figures_path.read_text())
    figures = [Figure.from_dict(f).to_dict() for f in recorded.get("figures", [])]
    skipped = recorded.get("skipped", [])
    failure = None
    if returncode is None:
        failure = f"timed out after {timeout:.0f} s"
    elif returncode != 0:
        failure = f"exit status {returncode}"
    elif not recorded:
        failure = "wrote no figures file"
    elif not figures and not skipped:
        failure = "recorded no figure and no skip"
    tail = None
    if failure is not None:
        tail = log_path.read_bytes()[-TAIL_CHARS:].decode(errors="replace")
    return {
        "name": bench.name,
        "script": bench.script,
        "args": args,
        "status": "ok" if failure is None else "failed",
        "failure": failure,
        "returncode": returncode,
        "seconds": round(seconds, 2),
        "peak_rss_mib": round(peak, 1),
        "finished": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "log": os.path.relpath(log_path, REPO),
        "figures": figures,
        "skipped": skipped,
        "failure_tail": tail,
    }


def run_all(
    chosen: list[Benchmark], quick: bool, out: Path, timeout: float
) -> list[dict[str, Any]]:
    """Every chosen benchmark in turn, with a line as each starts and ends."""
    logs = out / "logs"
    logs.mkdir(parents=True, exist_ok=True)
    entries = []
    with tempfile.TemporaryDirectory(prefix="gsf_run_all_") as work:
        for i, bench in enumerate(chosen, 1):
            step = f"[{i:>2}/{len(chosen)}] {bench.name}"
            args = " ".join(bench.quick if quick else bench.full)
            print(f"{step}: started ({bench.script} {args})".rstrip(), flush=True)
            entry = run_one(bench, quick, Path(work), logs, timeout)
            said = f"ok, {plural(len(entry['figures']), 'figure')}"
            if entry["skipped"]:
                said += f", {len(entry['skipped'])} skipped"
            if entry["failure"]:
                said = f"FAILED ({entry['failure']}){said[2:]}; log {entry['log']}"
            print(f"{step}: {said}, {entry['seconds']:.1f} s, {entry['peak_rss_mib']:.0f} MiB")
            for skip in entry["skipped"]:
                print(f"        skipped {skip['what']}: {skip['why']}")
            entries.append(entry)
    return entries


# ---------------------------------------------------------------------------------- rendering


def plural(count: int, noun: str) -> str:
    return f"{count} {noun}{'' if count == 1 else 's'}"


def number(value: float) -> str:
    """Three significant figures or so, thousands grouped: 1,209 / 12.3 / 0.105."""
    size = abs(value)
    if size >= 100:
        return f"{value:,.0f}"
    if size >= 10:
        return f"{value:.1f}"
    if size >= 1:
        return f"{value:.2f}"
    return f"{value:.3g}"


def cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def machine_line(results: dict[str, Any]) -> str:
    m = results["machine"]
    versions = ", ".join(f"{k} {v}" for k, v in m["versions"].items())
    kind = "quick sizes (a smoke test: these figures mean nothing)" if results["quick"] else (
        "the documented full sizes"
    )  # fmt: skip
    minutes = sum(b["seconds"] for b in results["benchmarks"]) / 60
    finished = sorted(b["finished"] for b in results["benchmarks"] if b.get("finished"))
    # --only runs merge into the previous table: say that its rows come from several runs
    spread = (
        f" Merged from runs between {finished[0]} and {finished[-1]} (--only): the Runs table of "
        "benchmarks/results.md says when each ran; compare ratios within a row, not across runs."
        if finished and finished[0][:13] != finished[-1][:13]
        else ""
    )
    return (
        f"Machine: {m['cpu']}, {m['logical_cores']} logical cores; {versions}; {m['date']}. "
        f"`benchmarks/run_all.py` at {kind}, {len(results['benchmarks'])} benchmarks in "
        f"{minutes:.1f} min.{spread}"
    )


def figure_rows(entries: list[dict[str, Any]]) -> list[str]:
    rows = [
        "| benchmark | figure | ours | baseline | ratio | target | met | peak MiB |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for entry in entries:
        for f in entry["figures"]:
            met = {True: "yes", False: "**no**", None: ""}[f["met"]]
            peak = "" if f["peak_mib"] is None else number(f["peak_mib"])
            baseline = f"{f['baseline']}: {number(f['baseline_value'])} {f['unit']}"
            ratio = f"{number(f['ratio'])} ({f['ratio_means']})"
            rows.append(
                f"| `{entry['name']}` | {cell(f['name'])} | {number(f['value'])} {f['unit']} | "
                f"{cell(baseline)} | {cell(ratio)} | {cell(f['target'] or '')} | {met} | {peak} |"
            )
    return rows


def run_rows(entries: list[dict[str, Any]]) -> list[str]:
    rows = [
        "| benchmark | arguments | status | seconds | process peak MiB | finished |",
        "|---|---|---|---|---|---|",
    ]
    for e in entries:
        status = "ok" if e["status"] == "ok" else f"**{e['status']}**: {e['failure']}"
        rows.append(
            f"| `{e['name']}` | `{e['script']} {' '.join(e['args'])}` | {cell(status)} | "
            f"{number(e['seconds'])} | {number(e['peak_rss_mib'])} | {e.get('finished', '')} |"
        )
    return rows


def render(results: dict[str, Any]) -> str:
    """The machine line, the table of figures, then what was skipped or failed."""
    entries = results["benchmarks"]
    lines = [machine_line(results), "", *figure_rows(entries), ""]
    lines.append(
        "ratio: as `ratio_means` says (ours / floor: lower is better; baseline / ours: higher "
        "is better); met: the ratio against the target, computed; peak MiB: the peak memory "
        "of ours as its script measures it (tracemalloc or RSS)."
    )
    notes = [
        f"- `{e['name']}` skipped {s['what']}: {s['why']}" for e in entries for s in e["skipped"]
    ]
    notes += [
        f"- `{e['name']}` FAILED: {e['failure']} (log: `{e['log']}`)"
        for e in entries
        if e["status"] != "ok"
    ]
    if notes:
        lines += ["", *notes]
    return "\n".join(lines) + "\n"


def update_docs(results: dict[str, Any], docs: Path = DOCS) -> None:
    """Replace docs/results.md's table between the run_all markers."""
    text = docs.read_text()
    if text.count(BEGIN) != 1 or text.count(END) != 1 or text.index(BEGIN) > text.index(END):
        raise SystemExit(f"error: {docs} needs one {BEGIN} ... {END} pair around the table")
    head, rest = text.split(BEGIN)
    _, tail = rest.split(END)
    note = "<!-- generated by benchmarks/run_all.py --update-docs from benchmarks/results.json -->"
    docs.write_text(f"{head}{BEGIN}\n{note}\n\n{render(results)}\n{END}{tail}")
    print(f"updated {os.path.relpath(docs, REPO)}")


# ------------------------------------------------------------------------------------ driving


def merged(out: Path, entries: list[dict[str, Any]], quick: bool) -> list[dict[str, Any]]:
    """With --only, the other benchmarks' entries of the previous results.json of the same
    kind on the same machine are kept, in table order."""
    path = out / "results.json"
    if not path.is_file():
        return entries
    old = json.loads(path.read_text())
    here = machine()
    same = (old["machine"]["cpu"], old["machine"]["logical_cores"]) == (
        here["cpu"],
        here["logical_cores"],
    )
    if old.get("schema") != SCHEMA or old["quick"] != quick or not same:
        print(f"note: {path} is of another kind or machine: only this run's entries are kept")
        return entries
    by_name = {e["name"]: e for e in old["benchmarks"]} | {e["name"]: e for e in entries}
    return [by_name[b.name] for b in BENCHMARKS if b.name in by_name]


def write(out: Path, results: dict[str, Any], with_json: bool = True) -> None:
    out.mkdir(parents=True, exist_ok=True)
    if with_json:
        (out / "results.json").write_text(json.dumps(results, indent=2) + "\n")
    runs = "\n".join(run_rows(results["benchmarks"]))
    (out / "results.md").write_text(
        f"# Benchmark results\n\n{render(results)}\n## Runs\n\n{runs}\n\nEach benchmark ran "
        "in a process of its own; its printed text is in `logs/NAME.log` beside this file "
        "(not kept in git).\n"
    )
    print(f"wrote {'results.json and ' if with_json else ''}results.md in {out}")


def parser() -> argparse.ArgumentParser:
    listing = "\n".join(
        f"  {b.name:<24}{b.what}; full: {' '.join(b.full) or '(defaults)'}" for b in BENCHMARKS
    )
    made = argparse.ArgumentParser(
        description=__doc__,
        epilog=f"benchmarks (name, what it measures, full-size arguments):\n{listing}",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    made.add_argument("--quick", action="store_true", help="tiny sizes: a smoke test (~1 min)")
    made.add_argument("--only", nargs="+", metavar="NAME", help="run these benchmarks only")
    made.add_argument(
        "--out",
        type=Path,
        default=None,
        help="folder of results.json, results.md and logs/ (default: benchmarks/, or "
        "benchmarks/quick/ with --quick)",
    )
    made.add_argument(
        "--update-docs",
        action="store_true",
        help="regenerate docs/results.md's speed table from this run (full sizes only)",
    )
    made.add_argument(
        "--render-only",
        action="store_true",
        help="run nothing: render OUT/results.md (and with --update-docs the docs) again from "
        "OUT/results.json",
    )
    made.add_argument(
        "--timeout",
        type=float,
        default=None,
        metavar="S",
        help="seconds a benchmark may run before it is killed (default 3600; 300 with --quick)",
    )
    return made


def main() -> None:
    args = parser().parse_args()
    out: Path = args.out or (HERE / "quick" if args.quick else HERE)
    if args.render_only:
        results = json.loads((out / "results.json").read_text())
        write(out, results, with_json=False)
    else:
        if args.update_docs and args.quick:
            raise SystemExit("error: --update-docs takes a full run's figures, not --quick's")
        chosen = select(args.only)
        timeout = args.timeout or (300.0 if args.quick else 3600.0)
        start = time.perf_counter()
        entries = run_all(chosen, args.quick, out, timeout)
        failed = [e["name"] for e in entries if e["status"] != "ok"]
        print(
            f"{len(entries)} benchmarks in {time.perf_counter() - start:.0f} s: "
            f"{len(entries) - len(failed)} ok" + (f", failed: {' '.join(failed)}" if failed else "")
        )
        if args.only:
            entries = merged(out, entries, args.quick)
        results = {
            "schema": SCHEMA,
            "quick": args.quick,
            "command": sys.argv[1:],
            "machine": machine(),
            "benchmarks": entries,
        }
        write(out, results)
    if args.update_docs:
        if results["quick"]:
            raise SystemExit("error: --update-docs takes a full run's figures, not --quick's")
        update_docs(results)
    if any(e["status"] != "ok" for e in results["benchmarks"]):
        sys.exit(1)


if __name__ == "__main__":
    main()
