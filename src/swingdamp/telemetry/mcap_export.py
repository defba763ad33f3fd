"""``swingdamp export RUN_DIR --mcap``: an older run folder's flight logs as one MCAP file.

The run's CSVs (identification, re-identification and damping logs; not the compute-time files)
are read as text and fed, in the order they were flown, through the live view's encoder
(:class:`swingdamp.telemetry.live_view.RowEncoder`): the file holds the same row channels and 3D scene as
the ``run.mcap`` written in flight, with the same values. What the CSVs do not hold (the step
reference, the stages and the event lines) is not in an exported file.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

from swingdamp.telemetry.live_view import MCAP_NAME, write_rows_mcap
from swingdamp.logs import read_log, sidecar_path


class ExportError(ValueError):
    """A run folder that cannot be exported (one line)."""


def run_logs(run_dir: Path) -> list[Path]:
    """The flight logs of a run folder, in the order they were flown (by their first time)."""
    found = []
    for path in sorted(Path(run_dir).glob("*.csv")):
        if path.stem.endswith("-compute"):
            continue
        try:
            with open(path, newline="", encoding="utf-8") as f:
                reader = csv.reader(f)
                header = next(reader, None)
                first = next(reader, None)
        except (OSError, UnicodeDecodeError):
            continue
        if not header or header[0] != "t" or "v_n" not in header or not first:
            continue
        try:
            t0 = float(first[0])
        except ValueError:
            continue
        found.append((t0, path))
    return [p for _, p in sorted(found)]


def _rows(path: Path, width: int):
    def rows():
        with open(path, newline="", encoding="utf-8") as f:
            reader = csv.reader(f)
            next(reader)
            for cells in reader:
                if len(cells) == width:  # a row cut by a crash is left out
                    yield cells
    return rows


def export_run(run_dir: str | Path, out: str | Path | None = None, force: bool = False) -> tuple[Path, dict]:
    """Write the run folder's logs to ``out`` (default RUN_DIR/run.mcap); (path, messages per topic)."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise ExportError(f"{run_dir}: not a run folder")
    logs = run_logs(run_dir)
    if not logs:
        raise ExportError(f"{run_dir}: no flight logs (CSV with t, v_n, ...) in it")
    path = Path(out) if out is not None else run_dir / MCAP_NAME
    if path.exists() and not force:
        raise ExportError(f"{path} exists (--force replaces it)")
    feeds, ts = [], None
    for log in logs:
        with open(log, newline="", encoding="utf-8") as f:
            columns = next(csv.reader(f))
        side = sidecar_path(log)
        try:
            meta = json.loads(side.read_text()) if side.exists() else {}
        except (OSError, json.JSONDecodeError):
            meta = {}
        ts = float(meta["ts"]) if "ts" in meta else ts
        feeds.append((log, columns, meta, _rows(log, len(columns))))
    if ts is None:  # no header says: the first log's t column's spacing
        ts = read_log(logs[0]).ts
    try:
        counts = write_rows_mcap(feeds, path, ts)
    except OSError as exc:
        raise ExportError(f"{path}: cannot write: {exc.strerror}") from None
    return path, counts
