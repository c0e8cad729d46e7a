"""Loaders of real significant-wave-height series (Mooloolaba buoy CSV, NDBC ``;`` text)."""

from __future__ import annotations

import functools
import lzma
import os
from datetime import datetime, timedelta
from pathlib import Path

import numpy as np

from sim.errors import RiskDataError

FILES = {
    "mooloolaba": "mooloolaba_waves_2017_2019.csv",
    "ndbc": "ndbc44007_ecbenchmarkA_1year.txt",
}
MISSING_BELOW = -90.0  # the buoy's missing marker is -99.9
MAX_HS_M = 30.0  # a value above this is not a wave height: malformed
MAX_BYTES = 64 * 1024 * 1024  # defensive limit on what is read from outside
MOOLOOLABA_STEP = timedelta(minutes=30)
NDBC_STEP = timedelta(hours=1)


PACKAGE_DATA = Path(__file__).resolve().parent / "data"  # the series, xz-compressed, SOURCES.md


def data_dir() -> Path:
    """``$HAMRL_DATA_DIR`` if set, else the package's own ``sim/data`` (shipped with the code)."""
    env = os.environ.get("HAMRL_DATA_DIR")
    return Path(env) if env else PACKAGE_DATA


def _in_folder(folder: Path, name: str) -> Path:
    """``folder/name``, or its compressed copy ``folder/name.xz`` where only that exists."""
    plain = folder / name
    packed = folder / f"{name}.xz"
    return packed if not plain.exists() and packed.exists() else plain


def resolve(source: str, path: str = "") -> Path:
    """The data file for ``source``: ``path`` (a file, or a folder holding the default name)."""
    if source not in FILES:
        raise RiskDataError(f"unknown risk source {source!r}: allowed {', '.join(FILES)}")
    if path:
        p = Path(path)
        return _in_folder(p, FILES[source]) if p.is_dir() else p
    return _in_folder(data_dir(), FILES[source])


def load_hs(source: str, path: str = "") -> np.ndarray:
    """Hs in metres on a regular time grid, missing values carried forward (read-only, cached)."""
    file = resolve(source, path)
    return _load_cached(source, str(file.resolve() if file.exists() else file))


@functools.lru_cache(maxsize=8)
def _load_cached(source: str, file: str) -> np.ndarray:
    lines = _read_lines(Path(file))
    if source == "mooloolaba":
        times, hs = parse_mooloolaba(lines, file)
        step = MOOLOOLABA_STEP
    else:
        times, hs = parse_ndbc(lines, file)
        step = NDBC_STEP
    series = regularise(times, hs, step, file)
    series.setflags(write=False)
    return series


def _read_lines(file: Path) -> list[str]:
    if not file.is_file():
        raise RiskDataError(
            f"{file}: line 0: file not found (set risk.path, or $HAMRL_DATA_DIR to the data folder)"
        )
    size = file.stat().st_size
    if size > MAX_BYTES:
        raise RiskDataError(f"{file}: line 0: file is {size} bytes, over the {MAX_BYTES} limit")
    try:
        if file.suffix == ".xz":
            with lzma.open(file, "rb") as f:
                raw = f.read(MAX_BYTES + 1)
            if len(raw) > MAX_BYTES:
                raise RiskDataError(f"{file}: line 0: unpacks to over the {MAX_BYTES} byte limit")
            return raw.decode("utf-8-sig").splitlines()
        return file.read_text(encoding="utf-8-sig").splitlines()
    except lzma.LZMAError as exc:
        raise RiskDataError(f"{file}: line 0: not a readable .xz file ({exc})") from None
    except UnicodeDecodeError as exc:
        raise RiskDataError(f"{file}: line 0: not UTF-8 text ({exc.reason})") from None


def _hs_value(text: str, file: str, lineno: int) -> float:
    try:
        value = float(text)
    except ValueError:
        raise RiskDataError(f"{file}: line {lineno}: Hs {text.strip()!r} is not a number") from None
    if not np.isfinite(value) or value <= MISSING_BELOW or value < 0:
        if value <= MISSING_BELOW:
            return np.nan
        raise RiskDataError(f"{file}: line {lineno}: Hs {value} is negative and not -99.9")
    if value > MAX_HS_M:
        raise RiskDataError(f"{file}: line {lineno}: Hs {value} m is above {MAX_HS_M} m")
    return value


def parse_mooloolaba(lines: list[str], file: str) -> tuple[list[datetime], np.ndarray]:
    """Rows ``date time,Hs,...``: M/D/YYYY in 2017-2018, DD/MM/YYYY from 2019 on."""
    if not lines or not lines[0].startswith("Date/Time,Hs"):
        head = lines[0][:60] if lines else ""
        raise RiskDataError(f"{file}: line 1: header {head!r} is not 'Date/Time,Hs,...'")
    times: list[datetime] = []
    hs: list[float] = []
    for lineno, line in enumerate(lines[1:], start=2):
        if not line.strip():
            continue
        fields = line.split(",")
        if len(fields) < 2:
            raise RiskDataError(f"{file}: line {lineno}: expected 'date time,Hs,...', got {line!r}")
        times.append(_mooloolaba_time(fields[0], file, lineno))
        hs.append(_hs_value(fields[1], file, lineno))
    if not times:
        raise RiskDataError(f"{file}: line 2: no data rows")
    return times, np.asarray(hs)


def _mooloolaba_time(text: str, file: str, lineno: int) -> datetime:
    try:
        date, clock = text.strip().split(" ")
        a, b, year = (int(x) for x in date.split("/"))
        hour, minute = (int(x) for x in clock.split(":"))
        month, day = (b, a) if year >= 2019 else (a, b)
        return datetime(year, month, day, hour, minute)
    except ValueError:
        raise RiskDataError(
            f"{file}: line {lineno}: date {text!r} is not M/D/YYYY H:MM (DD/MM/YYYY from 2019)"
        ) from None


def parse_ndbc(lines: list[str], file: str) -> tuple[list[datetime], np.ndarray]:
    """Rows ``YYYY-MM-DD-HH; Hs; Tz`` after one header line."""
    if not lines or not lines[0].lower().startswith("time"):
        head = lines[0][:60] if lines else ""
        raise RiskDataError(f"{file}: line 1: header {head!r} is not 'time (YYYY-MM-DD-HH); ...'")
    times: list[datetime] = []
    hs: list[float] = []
    for lineno, line in enumerate(lines[1:], start=2):
        if not line.strip():
            continue
        fields = line.split(";")
        if len(fields) < 2:
            raise RiskDataError(f"{file}: line {lineno}: expected 'YYYY-MM-DD-HH; Hs; Tz'")
        try:
            times.append(datetime.strptime(fields[0].strip(), "%Y-%m-%d-%H"))
        except ValueError:
            raise RiskDataError(
                f"{file}: line {lineno}: time {fields[0].strip()!r} is not YYYY-MM-DD-HH"
            ) from None
        hs.append(_hs_value(fields[1], file, lineno))
    if not times:
        raise RiskDataError(f"{file}: line 2: no data rows")
    return times, np.asarray(hs)


def regularise(times: list[datetime], hs: np.ndarray, step: timedelta, file: str) -> np.ndarray:
    """Sort by time, put on a regular grid of ``step``, carry the last value over gaps/missing."""
    t0 = min(times)
    offsets = np.array([(t - t0) / step for t in times])
    if not np.allclose(offsets, np.round(offsets)):
        raise RiskDataError(f"{file}: line 0: timestamps are not on a {step} grid")
    slot = np.round(offsets).astype(np.int64)
    order = np.argsort(slot, kind="stable")  # puts the one out-of-place Mooloolaba row back
    grid = np.full(int(slot.max()) + 1, np.nan)
    grid[slot[order]] = hs[order]
    valid = np.isfinite(grid)
    if not valid.any():
        raise RiskDataError(f"{file}: line 0: every Hs value is missing")
    idx = np.where(valid, np.arange(grid.size), 0)
    np.maximum.accumulate(idx, out=idx)
    first = int(np.argmax(valid))
    idx[:first] = first  # leading missing values take the first real one
    return grid[idx]
