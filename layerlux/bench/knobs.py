"""The bench's knob keys, in report order (light: the command line lists them in --help)."""

KNOBS = ("models", "grid", "hankel", "multipole", "mc", "basis", "precompute", "storage")
