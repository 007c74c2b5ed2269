"""`layerlux bench`: the --quick report end to end, and its handling of bad input.

The quick run is made once (module fixture) through the CLI entry point and
its README.md and PNGs are then checked: one section per knob, each with at
least one table whose time and error cells are plain numbers, the machine
header, and valid PNG files for every plot the report links.
"""

import math
import re
import time

import pytest

from layerlux.bench import KNOBS
from layerlux.cli import main

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
#: the section titles the report must have, one per knob, in order
TITLES = (
    "The model of a stack: diffusion against exact",
    "Radial samples of the profile grid",
    "The Hankel method",
    "Multipole pairs and the thin-layer switch",
    "Monte Carlo photon counts",
    "The number of basis functions",
    "Transport precompute",
    "float16 versus float32 transport storage, and the display mesh",
)


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench")
    t0 = time.perf_counter()
    rc = main(["bench", "--quick", "--out", str(out)])
    return rc, out, time.perf_counter() - t0


def _sections(text: str) -> dict[str, str]:
    parts = re.split(r"^## \d+\. (.+)$", text, flags=re.M)
    return {parts[i].strip(): parts[i + 1] for i in range(1, len(parts) - 1, 2)}


def _tables(body: str) -> list[tuple[list[str], list[list[str]]]]:
    """Markdown tables in a section: (header cells, rows of cells)."""
    out, lines = [], body.splitlines()
    i = 0
    while i < len(lines):
        if lines[i].startswith("| ") and i + 1 < len(lines) and lines[i + 1].startswith("| ---"):
            head = _cells(lines[i])
            rows = []
            i += 2
            while i < len(lines) and lines[i].startswith("| "):
                rows.append(_cells(lines[i]))
                i += 1
            out.append((head, rows))
        else:
            i += 1
    return out


def _cells(line: str) -> list[str]:
    # split on the column bars, not on the escaped \| inside a cell
    return [c.strip().replace("\\|", "|") for c in re.split(r"(?<!\\)\|", line.strip())[1:-1]]


def test_quick_run_succeeds(quick):
    # its duration (14-17 s here; the requirement is under 60 s) is measured by hand and stated in
    # the report it writes ("the whole run took ..."), not asserted: speed is never a unit test here
    rc, out, _ = quick
    assert rc == 0
    assert (out / "README.md").is_file()
    assert re.search(r"the whole run took \d+ s", (out / "README.md").read_text(encoding="utf-8"))


def test_report_header_names_the_machine(quick):
    _, out, _ = quick
    text = (out / "README.md").read_text(encoding="utf-8")
    for key in ("| date |", "| CPU |", "| cores |", "| Python |", "| numpy |", "| OpenGL renderer |", "| layerlux |"):
        assert key in text, key


def test_every_knob_has_a_table_with_numeric_time_and_error(quick):
    _, out, _ = quick
    sections = _sections((out / "README.md").read_text(encoding="utf-8"))
    assert tuple(sections) == TITLES
    assert len(TITLES) == len(KNOBS)
    for title, body in sections.items():
        tables = [t for t in _tables(body) if any(h.endswith("(ms)") for h in t[0])]
        assert tables, f"{title}: no table"
        for head, rows in tables:
            t_col = next(i for i, h in enumerate(head) if h.endswith("(ms)"))
            e_col = next(i for i, h in enumerate(head) if h.startswith("error:"))
            assert head[-1] == "reference"
            assert rows, f"{title}: empty table"
            for row in rows:
                assert len(row) == len(head)
                t, e = float(row[t_col]), float(row[e_col])
                assert math.isfinite(t) and t > 0, (title, row)
                assert math.isfinite(e) and e >= 0, (title, row)
                assert row[-1], (title, row)


def test_grid_errors_are_measured_not_constant(quick):
    # a check that the numbers are real measurements: the QFHT's error falls with the square
    # of the log step (product integration, second order), so from n = 256 to 16384 (64x
    # finer) it should fall ~4000x; 100x leaves room for the reference's own floor
    _, out, _ = quick
    body = _sections((out / "README.md").read_text(encoding="utf-8"))["Radial samples of the profile grid"]
    head, rows = _tables(body)[0]
    e_col = next(i for i, h in enumerate(head) if h.startswith("error:"))
    err = {row[0].split()[2]: float(row[e_col]) for row in rows if row[0].startswith("n = ")}
    assert err["256"] > 100 * err["16384"]


def test_plots_exist_and_are_png(quick):
    _, out, _ = quick
    text = (out / "README.md").read_text(encoding="utf-8")
    names = re.findall(r"!\[[^\]]*\]\(([^)]+\.png)\)", text)
    assert len(names) >= len(KNOBS)  # at least one plot per knob
    from PIL import Image

    for name in names:
        path = out / name
        data = path.read_bytes()
        assert data[:8] == PNG_SIGNATURE, name
        with Image.open(path) as im:
            im.verify()  # decodes the chunks and their checksums
        with Image.open(path) as im:
            assert im.size[0] > 100 and im.size[1] > 100, name


def test_bad_out_is_a_one_line_error(tmp_path, capsys):
    f = tmp_path / "not_a_dir.md"
    f.write_text("x")
    assert main(["bench", "--quick", "--out", str(f)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "error" in err and "not a directory" in err
    assert "Traceback" not in err


def test_unknown_knob_is_a_one_line_error(tmp_path, capsys):
    assert main(["bench", "--quick", "--only", "nonsense", "--out", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "unknown knob" in err
    assert not (tmp_path / "r").exists()  # nothing is made before the input is checked
