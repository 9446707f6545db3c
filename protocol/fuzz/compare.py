"""make fuzz-compare: libFuzzer and AFL++ side by side on the same C++ targets, the same budget.

    python -m floorloop.protocol.fuzz.compare --seconds 120

For each target (the decoder, the stateful robot target) both engines start from the same seeds
(the generated ones: the shared vectors and the robot sequences; with --repo-corpus also the repo's
minimised corpus, which already reaches nearly everything, so the engines' coverage would not
differ) at the same time, one core each, both with ASan and UBSan
(AFL++ through afl-clang-fast++ and its libFuzzer driver, so the harness is the same file). After
the budget each engine's corpus (AFL++'s queue) is replayed through the coverage build, and the
table gives executions, executions/s, line and branch coverage of the target's file and findings. AFL++ does
not call the harness's LLVMFuzzerCustomMutator; it mutates with its own stages.
"""
from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

from floorloop.protocol.fuzz.coverage import file_coverage, percent, profile
from floorloop.protocol.fuzz.libfuzzer import BUILD, CPP_TARGETS, FINDINGS, run_libfuzzer, seed_corpus
from floorloop.protocol.fuzz.run import COVERED_FILE

AFL_ENV = {"AFL_SKIP_CPUFREQ": "1", "AFL_I_DONT_CARE_ABOUT_MISSING_CRASHES": "1", "AFL_NO_UI": "1",
           "AFL_NO_AFFINITY": "1", "AFL_FAST_CAL": "1", "AFL_SKIP_CRASHES": "1"}


def afl_stats(out: Path) -> dict[str, str]:
    stats = {}
    path = out / "default" / "fuzzer_stats"
    if path.exists():
        for line in path.read_text().splitlines():
            key, _, value = line.partition(":")
            stats[key.strip()] = value.strip()
    return stats


def coverage_of(name: str, corpus: Path, file: str) -> tuple[float, float]:
    """Line and branch coverage (%) of one file by one corpus, through the coverage build."""
    with tempfile.TemporaryDirectory() as tmp:
        merged = profile({name: [corpus]}, Path(tmp))
        for path, cov in file_coverage({name: [corpus]}, merged).items():
            if Path(path).name == file:
                return percent(cov["lines"]), percent(cov["branches"])
    return 0.0, 0.0


def compare(name: str, seconds: int, repo_corpus: bool = False) -> list[tuple]:
    work = BUILD / "compare" / name
    shutil.rmtree(work, ignore_errors=True)
    seeds, lib_corpus, afl_out = work / "seeds", work / "libfuzzer", work / "afl"
    seed_corpus(name, seeds)
    for path in CPP_TARGETS[name].repo_corpus.glob("*") if repo_corpus else ():
        shutil.copy(path, seeds / f"repo-{path.name}")
    shutil.copytree(seeds, lib_corpus)
    afl = subprocess.Popen(["afl-fuzz", "-V", str(seconds), "-i", str(seeds), "-o", str(afl_out), "--",
                            str(BUILD / "afl" / CPP_TARGETS[name].binary)],
                           env=dict(os.environ, **AFL_ENV), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    _, lib = run_libfuzzer(name, [lib_corpus], seconds, background=True)
    lib_stats = lib.finish()
    afl_log, _ = afl.communicate()
    stats = afl_stats(afl_out)
    if not stats:
        print(afl_log[-3000:])
    crashes = int(stats.get("saved_crashes", stats.get("unique_crashes", "0")) or 0)
    if crashes:
        FINDINGS.mkdir(exist_ok=True)
        for crash in (afl_out / "default" / "crashes").glob("id:*"):
            shutil.copy(crash, FINDINGS / f"{name}-afl-{crash.name.replace(':', '_').replace(',', '_')}")
    file = COVERED_FILE[name]
    lib_cov = coverage_of(name, lib_corpus, file)
    afl_cov = coverage_of(name, afl_out / "default" / "queue", file)
    return [("libFuzzer", name, lib_stats.runs, lib_stats.rate, lib_cov, file, lib_stats.finding or "none"),
            ("AFL++", name, int(stats.get("execs_done", 0)), int(float(stats.get("execs_per_sec", 0))), afl_cov,
             file, f"{crashes} crashes" if crashes else "none")]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seconds", type=int, default=120, help="budget per engine and target")
    parser.add_argument("targets", nargs="*", default=list(CPP_TARGETS), help="some of " + ", ".join(CPP_TARGETS))
    parser.add_argument("--repo-corpus", action="store_true", help="start from the repo's corpus too")
    args = parser.parse_args(argv)
    rows = [row for name in args.targets for row in compare(name, args.seconds, args.repo_corpus)]
    start = "the generated seeds and the repo's corpus" if args.repo_corpus else "the generated seeds"
    print(f"\nlibFuzzer vs AFL++, {args.seconds} s each from {start}, both running at once (one core each), "
          "ASan + UBSan")
    print(f"{'engine':10s} {'target':11s} {'executions':>11s} {'exec/s':>8s} {'file':12s} {'lines':>7s} "
          f"{'branches':>8s}  findings")
    for engine, name, runs, rate, (lines, branches), file, finding in rows:
        print(f"{engine:10s} {name:11s} {runs:11d} {rate:8d} {file:12s} {lines:6.1f}% {branches:7.1f}%  {finding}")
    return 1 if any(row[6] != "none" for row in rows) else 0


if __name__ == "__main__":
    sys.exit(main())
