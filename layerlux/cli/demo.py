"""`layerlux demo`: the whole pipeline on the bundled sample data, in one command.

A thin wrapper over :func:`layerlux.demo.run_demo`: stage lines with the
elapsed time and a progress bar for the long stages go to stderr; the list of
outputs goes to stdout.
"""

from __future__ import annotations

import sys

from ._common import Progress, check_positive, parse_size


def register(sub) -> None:
    p = sub.add_parser(
        "demo",
        help="run acquire -> fit -> layered profile -> precompute -> render on the bundled sample data",
        description=(
            "Measure the bundled coated capture (sample_data/coated/: a 0.3 mm coat over a half-space base), fit a "
            "two-layer material to it, plot the layered profile against the ground truth, precompute the "
            "subsurface transport of the bundled bunny once and render it under the fitted material, two edits of "
            "it and the ground truth. Writes plots, materials, PNGs and summary.md into --out. Lengths in mm."
        ),
    )
    p.add_argument("--sample-dir", default="sample_data", metavar="DIR",
                   help="folder holding coated/ and bunny.ply (default sample_data)")  # fmt: skip
    p.add_argument("--out", default="out", metavar="DIR", help="output folder, made if missing (default out)")
    p.add_argument("--quick", action="store_true",
                   help="a fast, coarse run (20 mm bunny, ~1500 vertices, 96x72 pictures, a short fit): for tests")  # fmt: skip
    p.add_argument("--size-mm", type=float, metavar="S", help="the bunny's largest extent, mm (default 50; 20 with --quick)")
    p.add_argument("--vertices", type=int, metavar="N", help="vertex budget of the remesh (default 30000; 1500 with --quick)")
    p.add_argument("--size", metavar="WxH", help="picture size in pixels (default 800x600; 96x72 with --quick)")
    p.add_argument("--basis", type=int, metavar="N", help="profile basis functions (default 64; 16 with --quick)")
    cache = p.add_mutually_exclusive_group()
    cache.add_argument("--cache", metavar="DIR", help="transport cache folder (default: the user cache, as `render` uses)")
    cache.add_argument("--no-cache", action="store_true", help="neither read nor write the transport cache")
    p.set_defaults(func=run)


def run(args) -> int:
    from layerlux.demo import run_demo
    from layerlux.render import default_cache_dir

    size = parse_size(args.size, minimum=16) if args.size is not None else None
    check_positive(args.size_mm, "--size-mm")
    if args.vertices is not None and not 100 <= args.vertices <= 500_000:
        raise ValueError(f"--vertices must be an integer in [100, 500000], got {args.vertices}")
    if args.basis is not None and not 4 <= args.basis <= 1024:
        raise ValueError(f"--basis must be an integer in [4, 1024], got {args.basis}")
    cache = None if args.no_cache else (args.cache or default_cache_dir())
    bar: list = [None, None]  # (stage, Progress)

    def close_bar():
        if bar[1] is not None:
            bar[1].close()
        bar[0] = bar[1] = None

    def log(line: str) -> None:
        close_bar()
        print(line, file=sys.stderr, flush=True)

    def progress(stage: str, done: float, total: float) -> None:
        if bar[0] != stage:
            close_bar()
            bar[0], bar[1] = stage, Progress(total, f"  {stage:>10}")
        bar[1].update(done)

    try:
        result = run_demo(args.sample_dir, args.out, quick=args.quick, size_mm=args.size_mm, vertices=args.vertices,
                          image_size=size, basis=args.basis, cache=cache, log=log, progress=progress)  # fmt: skip
    finally:
        close_bar()
    res = result["fit"]
    print(f"fit: {res.status if res.success else 'NOT accepted: ' + res.status}, reduced chi2 {res.reduced_chi2:.3g}; "
          f"{sum(r['within_2sigma'] for r in result['parameters'])} of {len(result['parameters'])} parameters within "
          "2 sigma of the truth")  # fmt: skip
    for note in result["notes"]:
        print(f"note: {note}")
    for path in result["files"].values():
        print(f"wrote {path}")
    print(f"done in {result['total_s']:.1f} s")
    return 0
