"""The results committed under ``docs/`` are what the code on main produces.

Each result folder is written by one command (``RESULT_SETS``). The test runs that command, exactly
as the folder's own text quotes it, in a temporary directory and compares every committed table
(``.csv``, ``.md``) with the fresh one byte for byte: the commands are deterministic (fixed seeds,
bit-for-bit kernels), so any difference means the committed file is stale. A failure names the
file, the first differing cells (row and column) and the command that regenerates the folder.
Figures (``.png``) are compared by name only: their bytes depend on the matplotlib build; so are
files of speed measurements (``ResultSet.timings``), which differ at every run. A result table must
not contain a wall time.

Run time (2-core machine): ``fjm-reproduce`` ~6 s, ``fjm-sweep`` ~20 s, ``fjm-benchmark`` ~45 s
(up to twice that with other work on the cores).
"""

from __future__ import annotations

import csv
import io
import os
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
DOCS = REPO / "docs"
#: Suffixes compared byte for byte.
TABLE_SUFFIXES = (".csv", ".md")
#: How many differing cells a failure message lists.
MAX_REPORTED = 8
#: Seconds a command may take before the test gives up on it (the benchmark takes ~45 s).
COMMAND_TIMEOUT = 1800


@dataclass(frozen=True)
class ResultSet:
    """One committed result folder and the command that writes it.

    :param folder: the folder, relative to the repository (``docs/paper``).
    :param command: the command as documented; its first word is a console script of the package
        or ``python`` (this interpreter). It writes into ``folder`` relative to the working
        directory, so running it in a temporary directory quotes the same command in its output.
    :param timings: files of the folder that hold speed measurements of the machine that ran the
        command (not results: they differ at every run); checked by name only.
    """

    folder: str
    command: tuple[str, ...]
    timings: tuple[str, ...] = ()

    @property
    def regenerate(self) -> str:
        """The shell command to run from the repository's top folder."""
        return " ".join(self.command)


RESULT_SETS = (
    ResultSet("docs/paper", ("fjm-reproduce", "--out", "docs/paper")),
    ResultSet("docs/benchmark", ("fjm-benchmark", "--out", "docs/benchmark")),
    ResultSet("docs/sweep", ("fjm-sweep", "--load-mass", "0.5,0.75,0.9,1,1.25,1.5,2",
                             "--controllers", "rbcfc,cbc,afcfc,ladrc", "--seeds", "3", "--out", "docs/sweep")),
    ResultSet("docs/hardware/encoders", ("python", "-m", "fjm_agents.commands.encoder_report", "--out", "docs/hardware/encoders")),
    ResultSet("docs/hardware/saturation", ("python", "-m", "fjm_agents.commands.saturation_report",
                                           "--out", "docs/hardware/saturation"), timings=("speed.md",)),
)


def committed_files(result_set: ResultSet) -> list[str]:
    """Names of the files committed in ``result_set.folder`` (empty if it is not committed)."""
    folder = REPO / result_set.folder
    return sorted(p.name for p in folder.iterdir() if p.is_file()) if folder.is_dir() else []


def _executable(word: str) -> list[str]:
    if word == "python":
        return [sys.executable]
    beside = Path(sys.executable).with_name(word)  # the console script of this environment
    found = str(beside) if beside.exists() else shutil.which(word)
    if found is None:
        raise FileNotFoundError(f"console script {word!r} not found beside {sys.executable} nor on PATH "
                                "(install the package: pip install -e .)")
    return [found]


def produce(result_set: ResultSet, workdir: Path) -> Path:
    """Run ``result_set``'s command in ``workdir``; return the folder it wrote."""
    env = dict(os.environ, MPLBACKEND="Agg")
    cmd = _executable(result_set.command[0]) + list(result_set.command[1:])
    done = subprocess.run(cmd, cwd=workdir, env=env, capture_output=True, text=True, timeout=COMMAND_TIMEOUT)
    assert done.returncode == 0, (f"`{result_set.regenerate}` failed with status {done.returncode}:\n"
                                  f"{done.stdout[-3000:]}\n{done.stderr[-3000:]}")
    return workdir / result_set.folder


def _table_rows(name: str, text: str) -> list[list[str]]:
    """Cells of ``text``: CSV rows, or for markdown one row per line (a table line split at ``|``)."""
    if name.endswith(".csv"):
        return list(csv.reader(io.StringIO(text)))
    rows = []
    for line in text.split("\n"):
        stripped = line.strip()
        rows.append([c.strip() for c in stripped.strip("|").split("|")] if stripped.startswith("|") else [line])
    return rows


def _headers(name: str, rows: list[list[str]]) -> list[list[str] | None]:
    """For every row the header row it belongs to (the CSV's first row; a markdown table's first line)."""
    if name.endswith(".csv"):
        return [None] + [rows[0]] * (len(rows) - 1) if rows else []
    headers: list[list[str] | None] = []
    current = None
    for i, row in enumerate(rows):
        is_separator = len(row) > 1 and all(set(c) <= set("-: ") and c for c in row)
        nxt = rows[i + 1] if i + 1 < len(rows) else []
        if len(row) > 1 and nxt and all(set(c) <= set("-: ") and c for c in nxt) and len(nxt) == len(row):
            current = row  # a header line: the next line is |---|---|
        elif len(row) == 1:
            current = None
        headers.append(None if is_separator or row is current else current)
    return headers


def differences(name: str, committed: bytes, produced: bytes, limit: int = MAX_REPORTED) -> list[str]:
    """What differs between a committed table and a freshly produced one, cell by cell.

    :param name: the file's name (``.csv`` files are read as CSV, others as markdown/text lines).
    :param committed: the committed file's bytes.
    :param produced: the bytes the command wrote.
    :param limit: at most this many differences are listed (a last entry says how many more).
    :returns: one line per differing cell, row count or byte; empty when the bytes are equal.
    """
    if committed == produced:
        return []
    old, new = committed.decode("utf-8", "replace"), produced.decode("utf-8", "replace")
    old_rows, new_rows = _table_rows(name, old), _table_rows(name, new)
    headers = _headers(name, old_rows)
    found: list[str] = []
    for i in range(max(len(old_rows), len(new_rows))):
        if i >= len(old_rows) or i >= len(new_rows):
            extra = "produced" if i >= len(old_rows) else "committed"
            found.append(f"row count: committed {len(old_rows)}, produced {len(new_rows)} "
                         f"(first row only in the {extra} file: line {i + 1})")
            break
        a, b = old_rows[i], new_rows[i]
        if a == b:
            continue
        if len(a) != len(b):
            found.append(f"line {i + 1}: committed {len(a)} cells {a!r}, produced {len(b)} cells {b!r}")
            continue
        header = headers[i]
        for j, (x, y) in enumerate(zip(a, b)):
            if x != y:
                column = f"column {header[j]!r}" if header and j < len(header) else f"cell {j + 1}"
                row = f", row {a[0]!r}" if header and j > 0 else ""
                found.append(f"line {i + 1}{row}, {column}: committed {x!r}, produced {y!r}")
    if not found:  # the same cells: the bytes differ in quoting, spacing or line endings
        at = next(k for k in range(min(len(committed), len(produced)) + 1)
                  if k == min(len(committed), len(produced)) or committed[k] != produced[k])
        found.append(f"same cells, bytes differ from byte {at}: committed {committed[at:at + 20]!r}, "
                     f"produced {produced[at:at + 20]!r}")
    if len(found) > limit:
        found = found[:limit] + [f"... and {len(found) - limit} more"]
    return found


def stale_message(result_set: ResultSet, name: str, found: list[str]) -> str:
    """The failure message: which file, which cells, and how to regenerate."""
    return (f"{result_set.folder}/{name} is stale (it differs from what the code produces):\n  "
            + "\n  ".join(found)
            + f"\nRegenerate with `{result_set.regenerate}` from the repository's top folder and commit it.")


@pytest.fixture(scope="module")
def produced(tmp_path_factory):
    """``produced(result_set)``: the folder its command writes, run once per module."""
    runs: dict[ResultSet, Path] = {}

    def get(result_set: ResultSet) -> Path:
        if result_set not in runs:
            runs[result_set] = produce(result_set, tmp_path_factory.mktemp(Path(result_set.folder).name))
        return runs[result_set]

    return get


COMMITTED = [(s, name) for s in RESULT_SETS for name in committed_files(s)]


@pytest.mark.parametrize("result_set, name", COMMITTED, ids=[f"{s.folder}/{n}" for s, n in COMMITTED])
def test_committed_result_is_current(produced, result_set, name):
    fresh = produced(result_set) / name
    assert fresh.exists(), (f"{result_set.folder}/{name} is committed but `{result_set.regenerate}` no longer "
                            "writes it: remove it or regenerate the folder")
    if name.endswith(TABLE_SUFFIXES) and name not in result_set.timings:
        found = differences(name, (REPO / result_set.folder / name).read_bytes(), fresh.read_bytes())
        assert not found, stale_message(result_set, name, found)


@pytest.mark.parametrize("result_set", [s for s in RESULT_SETS if committed_files(s)], ids=lambda s: s.folder)
def test_every_produced_table_is_committed(produced, result_set):
    fresh = sorted(p.name for p in produced(result_set).iterdir() if p.name.endswith(TABLE_SUFFIXES))
    missing = sorted(set(fresh) - set(committed_files(result_set)))
    assert not missing, (f"`{result_set.regenerate}` writes {missing}, not committed in {result_set.folder}: "
                         "regenerate the folder and commit them")


def test_every_result_folder_has_a_command():
    """A folder of ``docs/`` holding a CSV is a result folder: it must be in RESULT_SETS to be checked."""
    known = {REPO / s.folder for s in RESULT_SETS}
    folders = sorted({p.parent for p in DOCS.rglob("*.csv")} - known)
    assert not folders, (f"result folders without a regeneration command in {Path(__file__).name}: "
                         f"{[str(f.relative_to(REPO)) for f in folders]}")


# The checker itself, on tampered copies (not on the results).

def _committed_or_skip(relative: str) -> bytes:
    path = REPO / relative
    if not path.exists():
        pytest.skip(f"{relative} is not committed")
    return path.read_bytes()


def test_checker_names_the_changed_csv_cell():
    original = _committed_or_skip("docs/benchmark/benchmark.csv")
    rows = list(csv.reader(io.StringIO(original.decode())))
    column = rows[0].index("rms_e1")
    before = rows[5][column]
    rows[5][column] = "0.5"
    out = io.StringIO()
    csv.writer(out, lineterminator="\n").writerows(rows)
    found = differences("benchmark.csv", original, out.getvalue().encode())
    assert len(found) == 1, found
    assert "line 6" in found[0] and "column 'rms_e1'" in found[0] and repr(rows[5][0]) in found[0]
    assert repr(before) in found[0] and "'0.5'" in found[0]
    message = stale_message(RESULT_SETS[1], "benchmark.csv", found)
    assert "docs/benchmark/benchmark.csv" in message and "fjm-benchmark --out docs/benchmark" in message


def test_checker_names_the_changed_markdown_table_cell():
    original = _committed_or_skip("docs/paper/table1.md")
    lines = original.decode().split("\n")
    i = next(k for k, line in enumerate(lines) if line.startswith("| RBCFC"))
    cells = lines[i].split("|")
    cells[2] = " 9.999 "
    lines[i] = "|".join(cells)
    found = differences("table1.md", original, "\n".join(lines).encode())
    assert len(found) == 1, found
    header = next(lines[k] for k in range(i, -1, -1) if lines[k + 1].startswith("|---") or lines[k + 1].startswith("| ---"))
    column = header.split("|")[2].strip()
    assert f"line {i + 1}" in found[0] and f"column {column!r}" in found[0] and "'RBCFC" in found[0]
    assert "'9.999'" in found[0]


def test_checker_reports_rows_and_bytes():
    original = b"a,b\n1,2\n3,4\n"
    assert differences("x.csv", original, original) == []
    assert "row count: committed 3, produced 2" in differences("x.csv", original, b"a,b\n1,2\n")[0]
    assert "bytes differ from byte 3" in differences("x.csv", original, b"a,b\r\n1,2\r\n3,4\r\n")[0]
    assert "line 1" in differences("x.md", b"Produced by `a`.\n", b"Produced by `b`.\n")[0]
    many = differences("x.csv", b"a\n" + b"1\n" * 20, b"a\n" + b"2\n" * 20)
    assert len(many) == MAX_REPORTED + 1 and many[-1] == f"... and {20 - MAX_REPORTED} more"
