"""Make profiles/data/diffusion_error_map.json: diffusion's measured error against the exact model.

    python scripts/make_diffusion_error_map.py [--out profiles/data/diffusion_error_map.json]

See layerlux.profiles.diffusion_error for what is measured.  Run it again whenever the exact tables or the
diffusion radiance change (tests/test_diffusion_error.py recomputes some entries and fails when the file is stale).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from layerlux.profiles import diffusion_error


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(Path(__file__).resolve().parents[1] / "profiles" / "data" / "diffusion_error_map.json"))
    args = ap.parse_args(argv)
    t0 = time.time()
    d = diffusion_error.make_map(progress=lambda f: print(f"{100 * f:.0f}% after {time.time() - t0:.0f} s", flush=True))
    out = Path(args.out)
    tmp = out.with_name(f".{out.name}.tmp")
    tmp.write_text(json.dumps(d, indent=1) + "\n")
    tmp.replace(out)  # whole or not at all
    print(f"wrote {out}: smallest entry {100 * min(min(min(x) for x in row) for row in d['error']):.1f} %")


if __name__ == "__main__":
    main()
