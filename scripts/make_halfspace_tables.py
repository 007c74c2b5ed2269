"""Make the exact half-space tables shipped as profiles/data/halfspace_tables.npz.

Two steps, so that the g values can run as separate processes (one per core):

    python scripts/make_halfspace_tables.py run --g 0.9 --packets 1500000 --out parts/
    python scripts/make_halfspace_tables.py run --g 0 0.5 0.75 --packets 1500000 --out parts/
    python scripts/make_halfspace_tables.py merge parts/ [more/ ...] --out profiles/data/halfspace_tables.npz

``run`` simulates the conservative half-space of :mod:`layerlux.profiles.halfspace_mc`
for each g and every index node, and writes one ``g<value>.npz`` per g;
``merge`` packs them into the table file (float32 arrays, no pickles) with a
provenance record: photons, seeds, the machine, wall times and the numba
and numpy versions.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from layerlux.profiles.halfspace_mc import TableGrid, combine_runs, load_run, simulate_halfspace, write_table

#: refractive-index nodes of the tables
ETAS = (1.0, 1.2, 1.3, 1.4, 1.5, 1.6, 1.8, 2.0)


def _run(args) -> None:
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    grid = TableGrid(n_max_transport=args.n_max_transport)
    for g in args.g:
        t0 = time.time()
        last = [0.0]

        def progress(f, g=g):
            if f - last[0] >= 0.1 or f >= 1.0:
                last[0] = f
                print(f"g={g}: {100 * f:.0f}% after {time.time() - t0:.0f} s", flush=True)

        run = simulate_halfspace(g, ETAS, args.packets, grid=grid, seed=args.seed, progress=progress)
        np.savez_compressed(
            out / f"g{g:.3f}.npz", g=run.g, etas=run.etas, n_edges=run.n_edges, H=run.H, H_groups_m0=run.H_groups_m0,
            rho2=run.rho2, single=run.single, truncated=run.truncated, n_packets=run.n_packets, seed=run.seed,
            events=run.events, elapsed_s=run.elapsed_s, x_lo=grid.x_lo, x_hi=grid.x_hi, per_decade=grid.per_decade,
            n_moments=grid.n_moments, n_max_transport=grid.n_max_transport,
        )  # fmt: skip
        print(f"g={g}: {run.n_packets} packets, {run.events / run.n_packets:.0f} events each, {run.elapsed_s:.0f} s")


def _merge(args) -> None:
    parts = [p for d in args.parts for p in Path(d).glob("g*.npz")]
    if not parts:
        sys.exit(f"no g*.npz in {args.parts}")
    by_g: dict[float, list] = {}
    for p in parts:
        run = load_run(p)
        by_g.setdefault(run.g, []).append(run)
    runs = [combine_runs(rs) for rs in by_g.values()]
    seeds = {g: [r.seed for r in rs] for g, rs in by_g.items()}
    write_table(runs, args.out, made_by="scripts/make_halfspace_tables.py (layerlux.profiles.halfspace_mc)", seeds=seeds)
    print(f"wrote {args.out}: {Path(args.out).stat().st_size / 1e6:.1f} MB, g = {[r.g for r in runs]}")


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run", help="simulate some g values")
    r.add_argument("--g", type=float, nargs="+", required=True)
    r.add_argument("--packets", type=int, default=1_500_000)
    r.add_argument("--seed", type=int, default=20261216)
    r.add_argument("--n-max-transport", type=int, default=2048)
    r.add_argument("--out", required=True)
    m = sub.add_parser("merge", help="pack the parts into the table file")
    m.add_argument("parts", nargs="+", help="folders of g*.npz runs; runs of the same g (other seeds) are pooled")
    m.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    (_run if args.cmd == "run" else _merge)(args)


if __name__ == "__main__":
    main()
