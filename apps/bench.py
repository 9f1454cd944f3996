"""linkvla-bench: the toolkit's benchmarks, one subcommand each, every one writing a JSON report.

    linkvla-bench roofline                      # this CPU's GEMM rates and memory bandwidth
    linkvla-bench plans --model internvl2-1b    # C2F against AR; the runtime against PyTorch eager
    linkvla-bench SUBCOMMAND --help             # its own flags

Every subcommand takes --runs (timed repetitions: medians over them, after a warm-up), --threads (pinned
cores and intra-op threads, default 2) and --report PATH (default bench-SUBCOMMAND.json). It prints its rows
as a markdown table and writes the report: the command, date, git revision, CPU, package versions, settings
and results. docs/tables.py renders the same table from a committed report (docs/reports/bench/).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
from pathlib import Path

from linkvla.bench import SUBCOMMANDS, subcommand
from linkvla.bench.common import BenchError, report
from linkvla.profiling.profile_run import restrict_cores
from linkvla.profiling.profile_spec import ProfileError
from linkvla.profiling.report import header

# what each extra brings, for the error when a subcommand's package is missing
EXTRAS = "pip install -e '.[dev]' (torch first, README), or the extras the subcommand's --help names"


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="linkvla-bench", description=__doc__.splitlines()[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__.split("\n", 2)[2])
    subs = p.add_subparsers(dest="bench", required=True, metavar="SUBCOMMAND")
    for name in SUBCOMMANDS:
        mod = subcommand(name)
        s = subs.add_parser(name, help=mod.HELP, description=mod.__doc__.split("\n", 1)[0],
                            formatter_class=argparse.RawDescriptionHelpFormatter, epilog=mod.__doc__.split("\n", 1)[1])
        s.add_argument("--runs", type=int, default=mod.RUNS, help=f"timed repetitions (default {mod.RUNS})")
        s.add_argument("--threads", type=int, default=2, help="pinned cores and intra-op threads (default 2)")
        s.add_argument("--report", type=Path, help=f"JSON report path (default bench-{name}.json)")
        mod.add_arguments(s)
    return p


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    args = build_parser().parse_args(argv)
    if args.runs < 1:
        print(f"linkvla-bench {args.bench}: --runs must be at least 1, got {args.runs}", file=sys.stderr)
        return 2
    mod = subcommand(args.bench)
    head = header(["linkvla-bench", *argv])
    try:
        restrict_cores(args.threads)
        with contextlib.redirect_stdout(sys.stderr):  # what the libraries print is not the table
            results = mod.run(args)
    except (BenchError, ProfileError) as e:
        print(f"linkvla-bench {args.bench}: {e}", file=sys.stderr)
        return 2
    except ModuleNotFoundError as e:
        print(f"linkvla-bench {args.bench}: needs the Python package {e.name!r}, which is not installed: {EXTRAS}",
              file=sys.stderr)
        return 2
    settings = {k: v for k, v in vars(args).items() if k not in ("bench", "report")}
    out = args.report or Path(f"bench-{args.bench}.json")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report(args.bench, head, settings, results), indent=1, default=str) + "\n")
    print(mod.table(results).markdown())
    print(f"report: {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
