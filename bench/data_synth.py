"""Benchmark: ``mtpgo data synth`` generation time per scenario, one worker vs several.

Run ``python -m bench.data_synth`` (``--help`` for options). For each scenario it generates
``--minutes`` minutes of traffic split into ``--recordings`` recordings twice, in the same run: with one
worker process (the baseline) and with ``--workers`` workers, into temporary directories, and prints
the wall time, the CPU time (this process and its SUMO/worker children), the real-time factor
(recorded time over wall time) and the speed-up of the parallel run over the baseline. Both runs
must write identical files (same seed), which it checks.
"""

from __future__ import annotations

import argparse
import filecmp
import resource
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path

from mtpgo.data.synth import SCENARIOS, synthesize


def _cpu() -> float:
    """CPU time [s] of this process plus its finished children (SUMO, netconvert, pool workers)."""
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return time.process_time() + ru.ru_utime + ru.ru_stime


def _run(
    name: str, minutes: float, recordings: int, workers: int, seed: int, out: Path
) -> tuple[float, float]:
    wall0, cpu0 = time.perf_counter(), _cpu()
    synthesize(SCENARIOS[name], minutes, seed, out, recordings=recordings, workers=workers)
    return time.perf_counter() - wall0, _cpu() - cpu0


def _same_files(a: Path, b: Path) -> bool:
    names = sorted(p.name for p in (a / "data").iterdir())
    match, mismatch, errors = filecmp.cmpfiles(a / "data", b / "data", names, shallow=False)
    return not mismatch and not errors and len(match) == len(names)


def main(argv: Sequence[str] | None = None) -> None:
    """Parse ``argv`` and print one table row per scenario and worker count."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=10.0)
    parser.add_argument("--recordings", type=int, default=4)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--scenario", choices=sorted(SCENARIOS), action="append")
    args = parser.parse_args(argv)
    print(f"{'scenario':<11} {'workers':>7} {'wall s':>8} {'cpu s':>8} {'x real time':>11} {'speed-up':>8}")
    for name in args.scenario or sorted(SCENARIOS):
        with tempfile.TemporaryDirectory() as tmp:
            base, par = Path(tmp) / "base", Path(tmp) / "par"
            wall1, cpu1 = _run(name, args.minutes, args.recordings, 1, args.seed, base)
            wall_n, cpu_n = _run(name, args.minutes, args.recordings, args.workers, args.seed, par)
            rt = args.minutes * 60.0
            for n, wall, cpu in ((1, wall1, cpu1), (args.workers, wall_n, cpu_n)):
                print(f"{name:<11} {n:>7} {wall:>8.1f} {cpu:>8.1f} {rt / wall:>11.1f} {wall1 / wall:>8.2f}")
            print(f"{name:<11} identical files across worker counts: {_same_files(base, par)}")


if __name__ == "__main__":
    main()
