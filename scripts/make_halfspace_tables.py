"""Make the exact half-space tables shipped as profiles/data/halfspace_tables.npz.

Two steps, so that the g values can run as separate processes (one per core), or on a dask cluster:

    python scripts/make_halfspace_tables.py run --g 0.9 --packets 1500000 --out parts/
    python scripts/make_halfspace_tables.py run --g 0 0.5 0.75 --packets 1500000 --out parts/
    python scripts/make_halfspace_tables.py run --g 0 0.5 0.75 0.9 --parts 8 --scheduler tcp://HOST:8786 --out parts/
    python scripts/make_halfspace_tables.py merge parts/ [more/ ...] --out profiles/data/halfspace_tables.npz
    python scripts/make_halfspace_tables.py merge --keep OLD.npz --normal normal_parts/ --out NEW.npz

``run`` simulates the conservative half-space of :mod:`layerlux.profiles.halfspace_mc`
for each g and every index node, and writes one ``g<value>.npz`` per g;
``merge`` packs them into the table file (float32 arrays, no pickles) with a
provenance record: photons, seeds, the machine, wall times and the numba
and numpy versions.  Every run also scores the collision estimator of the
radiance along the normal (U); ``merge --normal`` takes U from runs of its
own (fewer packets serve: it scores every event, not the few exits near the
normal) and keeps the moments of the parts or of ``--keep``.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import numpy as np

from layerlux.profiles.halfspace_mc import (TableGrid, combine_runs, load_run, runs_of_table, simulate_halfspace,
                                           write_table)

#: refractive-index nodes of the tables
ETAS = (1.0, 1.2, 1.3, 1.4, 1.5, 1.6, 1.8, 2.0)


def simulate_part(g: float, packets: int, seed: int, n_max_transport: int, out: str, name: str, verbose=False) -> dict:
    """One (g, seed) run of the table's Monte Carlo, written as ``out/name``; a summary row (a cluster task)."""
    grid = TableGrid(n_max_transport=n_max_transport)
    t0 = time.time()
    last = [0.0]

    def progress(f):
        if verbose and (f - last[0] >= 0.1 or f >= 1.0):
            last[0] = f
            print(f"g={g}: {100 * f:.0f}% after {time.time() - t0:.0f} s", flush=True)

    run = simulate_halfspace(g, ETAS, packets, grid=grid, seed=seed, progress=progress)
    path = Path(out) / name
    tmp = path.with_name(f".{path.stem}.tmp.npz")
    np.savez_compressed(
        tmp, g=run.g, etas=run.etas, n_edges=run.n_edges, H=run.H, H_groups_m0=run.H_groups_m0,
        rho2=run.rho2, single=run.single, truncated=run.truncated, n_packets=run.n_packets, seed=run.seed,
        events=run.events, elapsed_s=run.elapsed_s, x_lo=grid.x_lo, x_hi=grid.x_hi, per_decade=grid.per_decade,
        n_moments=grid.n_moments, n_max_transport=grid.n_max_transport, **({} if run.U is None else {"U": run.U}),
    )  # fmt: skip
    tmp.replace(path)  # a part is there whole or not at all
    return {"g": g, "seed": seed, "packets": run.n_packets, "events": int(run.events), "elapsed_s": run.elapsed_s,
            "file": str(path)}  # fmt: skip


def _run(args) -> None:
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    # --parts K: each g in K independent runs of packets / K with seeds seed, seed + 1, ...; merge pools them
    per = -(-args.packets // args.parts)
    jobs = [(g, per, args.seed + k, args.n_max_transport, str(out),
             f"g{g:.3f}.npz" if args.parts == 1 else f"g{g:.3f}_s{args.seed + k}.npz")
            for g in args.g for k in range(args.parts)]  # fmt: skip
    if args.scheduler is None and args.jobs == 1:
        for job in jobs:
            row = simulate_part(*job, verbose=True)
            print(f"g={row['g']}: {row['packets']} packets, {row['events'] / row['packets']:.0f} events each, "
                  f"{row['elapsed_s']:.0f} s")  # fmt: skip
        return
    from layerlux.cluster import TaskRecords, content_key, open_client, run_items

    items = [(content_key("halfspace-table", job[:4], job[5]), job) for job in jobs]
    with open_client(args.scheduler, args.jobs) as client:
        rows = run_items(client, simulate_part, items, TaskRecords(out / ".layerlux-tasks"),
                         still_good=lambda row: Path(row["file"]).exists(),
                         progress=lambda d, f, r, t: print(f"{d} of {t} parts done", flush=True))  # fmt: skip
    for row in rows:
        print(f"g={row['g']} seed {row['seed']}: {row['packets']} packets, {row['elapsed_s']:.0f} s on "
              f"{row.get('worker')}{' (earlier run)' if row.get('reused') else ''}")  # fmt: skip


def _pooled(folders) -> dict:
    """g -> the runs of the g*.npz files in ``folders`` (other seeds of one g pooled later)."""
    by_g: dict[float, list] = {}
    for p in (p for d in folders for p in Path(d).glob("g*.npz")):
        run = load_run(p)
        by_g.setdefault(run.g, []).append(run)
    return by_g


def _merge(args) -> None:
    if not args.parts and not args.keep:
        sys.exit("merge needs folders of parts, or --keep with a table file")
    by_g = _pooled(args.parts)
    if args.parts and not by_g:
        sys.exit(f"no g*.npz in {args.parts}")
    runs = [combine_runs(rs) for rs in by_g.values()]
    seeds = {g: [r.seed for r in rs] for g, rs in by_g.items()}
    if args.keep:
        # the g nodes of an earlier table that the parts do not give again, as they are (seeds from its provenance)
        try:
            old, prov = runs_of_table(args.keep)
        except (OSError, ValueError, KeyError) as e:
            sys.exit(f"--keep {args.keep}: not a readable table file ({e})")
        if runs and (not np.array_equal(old[0].etas, runs[0].etas) or old[0].grid != runs[0].grid):
            sys.exit(f"--keep {args.keep}: its index nodes or grid differ from the parts'")
        old_seeds = {float(row["g"]): row["seeds"] for row in prov.get("per_g", [])}
        for run in old:
            if run.g not in by_g:
                runs.append(run)
                seeds[run.g] = old_seeds.get(run.g, [run.seed])
    normal_rows = {}
    if args.normal:
        # the collision estimator's normal radiance U from runs of its own (the moments' H stay those above)
        by_g_u = _pooled(args.normal)
        for i, run in enumerate(runs):
            if run.g not in by_g_u:
                sys.exit(f"--normal {args.normal}: no run of g = {run.g}")
            u = combine_runs(by_g_u[run.g])
            if u.U is None or not np.array_equal(u.etas, run.etas) or u.grid != run.grid:
                sys.exit(f"--normal {args.normal}: the runs of g = {run.g} hold no U, or differ in index nodes or grid")
            runs[i] = dataclasses.replace(run, U=u.U)
            normal_rows[run.g] = {"packets": u.n_packets, "seeds": [r.seed for r in by_g_u[run.g]],
                                  "events": u.events, "elapsed_s": round(u.elapsed_s, 1)}  # fmt: skip
    write_table(runs, args.out, made_by="scripts/make_halfspace_tables.py (layerlux.profiles.halfspace_mc)", seeds=seeds,
                normal_runs=normal_rows)  # fmt: skip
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
    r.add_argument("--parts", type=int, default=1, help="split each g into this many seeded runs (merge pools them)")
    r.add_argument("--jobs", type=int, default=1, help="run the parts on a local dask cluster of this many workers")
    r.add_argument("--scheduler", help="run the parts on the dask scheduler at this address")
    m = sub.add_parser("merge", help="pack the parts into the table file")
    m.add_argument("parts", nargs="*", help="folders of g*.npz runs; runs of the same g (other seeds) are pooled")
    m.add_argument("--keep", help="an earlier table file whose g nodes stay where the parts give no run of them")
    m.add_argument("--normal", nargs="+", help="folders of runs whose normal radiance U the table takes (its H "
                   "from the parts or --keep); U is scored by the same walks, so a run of fewer packets serves")
    m.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    (_run if args.cmd == "run" else _merge)(args)


if __name__ == "__main__":
    main()
