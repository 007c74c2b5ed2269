"""Make the oblique-incidence half-space table shipped as profiles/data/incidence_table.npz.

Two steps, so that the g values can run as separate processes (one per core):

    python scripts/make_incidence_table.py run --g 0 0.5 --packets 200000 --out parts/
    python scripts/make_incidence_table.py run --g 0.75 0.9 --packets 100000 --out parts/
    python scripts/make_incidence_table.py merge parts/ --out profiles/data/incidence_table.npz

``run`` simulates the conservative half-space of :mod:`layerlux.profiles.halfspace_mc`
for each g, each entering cosine of :data:`layerlux.profiles.incidence.MU_NODES`
and every index node of the exact tables, and writes one ``g<value>.npz`` per
g; ``merge`` packs them with a provenance record (packets, seeds, machine,
times, versions).  Only totals over the surface are kept: radial bins are not
needed for a broad beam.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import numba
import numpy as np

from layerlux.profiles.halfspace_mc import TableGrid, simulate_halfspace
from layerlux.profiles.incidence import MU_NODES, TABLE_FORMAT

#: the exact tables' index nodes (scripts/make_halfspace_tables.py)
ETAS = (1.0, 1.2, 1.3, 1.4, 1.5, 1.6, 1.8, 2.0)
#: one radial bin is enough: everything is summed over the surface
GRID = dict(x_lo=1.0, x_hi=10.0, per_decade=1, n_moments=4)


def _run(args) -> None:
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    grid = TableGrid(n_max_transport=args.n_max_transport, **GRID)
    for g in args.g:
        t0 = time.time()
        H, single, trunc, events, elapsed = [], [], [], 0, 0.0
        edges = None
        for mu in MU_NODES:
            run = simulate_halfspace(g, ETAS, args.packets, grid=grid, seed=args.seed, mu_in=mu)
            H.append(run.H.sum(axis=1))  # (E, NB, M)
            single.append(run.single)
            trunc.append(run.truncated)
            events += run.events
            elapsed += run.elapsed_s
            edges = run.n_edges
            print(f"g={g} mu={mu}: {run.events / run.n_packets:.0f} events per packet, "
                  f"{time.time() - t0:.0f} s so far", flush=True)  # fmt: skip
        np.savez_compressed(
            out / f"g{g:.3f}.npz", g=g, etas=np.array(ETAS), mu=np.array(MU_NODES), n_edges=edges,
            H=np.stack(H, axis=1), single=np.stack(single, axis=1), truncated=np.stack(trunc, axis=1),
            n_packets=args.packets, seed=args.seed, events=events, elapsed_s=elapsed,
            n_max_transport=args.n_max_transport,
        )  # fmt: skip


def _merge(args) -> None:
    parts = sorted(p for d in args.parts for p in Path(d).glob("g*.npz"))
    if not parts:
        sys.exit(f"no g*.npz in {args.parts}")
    runs = []
    for p in parts:
        with np.load(p) as z:
            runs.append({k: z[k] for k in z.files})
    runs.sort(key=lambda d: float(d["g"]))
    gs = np.array([float(d["g"]) for d in runs])
    nb_max = max(d["n_edges"].size for d in runs)
    E, U, _, M = runs[0]["H"].shape
    H = np.zeros((gs.size, E, U, nb_max - 1, M), np.float32)
    edges = np.full((gs.size, nb_max), -1, np.int64)
    for i, d in enumerate(runs):
        nb = d["n_edges"].size - 1
        H[i, :, :, :nb] = d["H"]
        edges[i, : nb + 1] = d["n_edges"]
    prov = {
        "made_by": "scripts/make_incidence_table.py (layerlux.profiles.halfspace_mc, mu_in)",
        "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
        "machine": platform.platform(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "numba": numba.__version__,
        "per_g": [{"g": float(d["g"]), "packets_per_mu": int(d["n_packets"]), "seed": int(d["seed"]),
                   "events": int(d["events"]), "elapsed_s": round(float(d["elapsed_s"]), 1),
                   "n_max_transport": int(d["n_max_transport"])} for d in runs],  # fmt: skip
        "units": "H: exit weight x mu_o^m (mu_o in air) per entering packet, summed over the surface, per count bin",
    }
    np.savez_compressed(args.out, format=TABLE_FORMAT, g=gs, etas=runs[0]["etas"], mu=runs[0]["mu"], n_edges=edges,
                        H=H, single=np.stack([d["single"] for d in runs]),
                        truncated=np.stack([d["truncated"] for d in runs]), provenance=json.dumps(prov))  # fmt: skip
    print(f"wrote {args.out}: {Path(args.out).stat().st_size / 1e3:.0f} kB, g = {gs.tolist()}")


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run", help="simulate some g values")
    r.add_argument("--g", type=float, nargs="+", required=True)
    r.add_argument("--packets", type=int, default=200_000, help="packets per entering cosine")
    r.add_argument("--seed", type=int, default=20261217)
    r.add_argument("--n-max-transport", type=int, default=2048)
    r.add_argument("--out", required=True)
    m = sub.add_parser("merge", help="pack the parts into the table file")
    m.add_argument("parts", nargs="+")
    m.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    _run(args) if args.cmd == "run" else _merge(args)


if __name__ == "__main__":
    main()
