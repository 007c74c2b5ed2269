"""Start-up time of the command line: `layerlux --help` and `layerlux profile --help` (target <= 0.3 s each).

Each command runs as a fresh process (what a user types), ``--repeat`` times;
the report gives the median wall time and its ratio to a bare
``python -c pass`` measured in the same run (the interpreter's own start-up,
which no import strategy can remove).

    .venv/bin/python benchmarks/bench_cli_startup.py [--repeat 15] [--out benchmarks/reports/cli_startup.md]
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import machine  # noqa: E402

HERE = Path(__file__).resolve().parent
CASES = (
    ("python -c pass (baseline)", [sys.executable, "-c", "pass"]),
    ("layerlux --help", [sys.executable, "-m", "layerlux", "--help"]),
    ("layerlux profile --help", [sys.executable, "-m", "layerlux", "profile", "--help"]),
    ("layerlux fit --help", [sys.executable, "-m", "layerlux", "fit", "--help"]),
)


def _median_s(cmd: list[str], repeat: int) -> float:
    subprocess.run(cmd, check=True, capture_output=True)  # warm the file cache
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        subprocess.run(cmd, check=True, capture_output=True)
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=15)
    ap.add_argument("--out", default=str(HERE / "reports" / "cli_startup.md"))
    args = ap.parse_args(argv)
    if args.repeat < 1:
        sys.exit(f"--repeat must be >= 1, got {args.repeat}")
    t = {name: _median_s(cmd, args.repeat) for name, cmd in CASES}
    base = t[CASES[0][0]]
    lines = ["# Command-line start-up", "",
             f"Machine: {machine()}. Run {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())} by "
             f"`benchmarks/bench_cli_startup.py`, median of {args.repeat} fresh processes each.", "",
             "| command | median | ratio to `python -c pass` | target |", "| --- | --- | --- | --- |"]  # fmt: skip
    for name, _ in CASES:
        target = "-" if name.startswith("python") else "<= 0.3 s"
        lines.append(f"| `{name}` | {t[name]:.3f} s | {t[name] / base:.2f} | {target} |")
    Path(args.out).write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
