"""Sweep throughput with 1 and 2 local workers, and the ratio (same sweep, same machine, same run).

Each measurement runs the same tiny sweep (4 replicas of ``data_samples/twin/tiny.toml``, a
250-grain hopper, 2 discharges each) into a fresh directory with ``hopperlab.sim.sweep.run_sweep`` and the ``local``
executor. Prints replicas per hour and discharges per hour for each worker count and the
2-worker / 1-worker throughput ratio (ideal: the number of free cores).

    python bench/sweep.py [--executor local|dask]
"""

import argparse
import tempfile
import time
from pathlib import Path

from hopperlab.sim.sweep import DEFAULT_EXECUTOR, load_sweep, run_sweep

BASE = (Path(__file__).resolve().parent.parent / "data_samples" / "twin" / "tiny.toml").read_text()

SWEEP = """
base = "base.toml"
replicas = 2
discharges_per_point = 4
[axes]
"geometry.outlet_d" = [2.5, 2.7]
"""


def measure(workers, executor):
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        (tmp / "base.toml").write_text(BASE)
        (tmp / "sweep.toml").write_text(SWEEP)
        t0 = time.monotonic()
        index = run_sweep(load_sweep(tmp / "sweep.toml"), tmp / "out", executor=executor, workers=workers,
                          progress=False)
        wall = time.monotonic() - t0
    discharges = sum(r["discharges"] for r in index)
    return {"workers": workers, "wall_s": wall, "replicas_per_h": 3600 * len(index) / wall,
            "discharges_per_h": 3600 * discharges / wall, "cpu_s": sum(r.get("cpu_s") or 0 for r in index)}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--executor", choices=("local", "dask"), default=DEFAULT_EXECUTOR)
    args = ap.parse_args()
    results = [measure(w, args.executor) for w in (1, 2)]
    for r in results:
        print(f"{args.executor} workers={r['workers']}: {r['wall_s']:.1f} s wall, {r['replicas_per_h']:.0f} replicas/h, "
              f"{r['discharges_per_h']:.0f} discharges/h, {r['cpu_s']:.1f} CPU s in LAMMPS runs")
    print(f"throughput ratio 2 workers / 1 worker: {results[1]['replicas_per_h'] / results[0]['replicas_per_h']:.2f}")


if __name__ == "__main__":
    main()
