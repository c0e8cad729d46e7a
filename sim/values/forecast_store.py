"""Fitted risk forecasts kept on disk, so that a UAV process reads its fit instead of making it.

``RiskForecast`` is fitted on the whole risk series: the wave data parsed, then a least-squares
problem over every position of it, tens of MB held for a moment and kept resident by the
allocator after. Each of a swarm's UAV processes reading its values (``sim.values.row_values``)
would make the same fit at start. ``stored_forecast`` keys the fit by everything it depends on
(the risk config, the data file's size and time, the history, horizon and shift, the code and
numpy's version), makes it once in a child process under a file lock, and from then on reads
its coefficients (a few kB): the floats of a fit made in the process.

The folder is ``$HAMRL_CACHE`` if set, else ``hamrl-<uid>`` in the system's temporary folder.
Where it cannot be written, the fit is made in the process.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import logging
import os
import subprocess
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from configs.env import RiskConfig
from sim.values.forecast import RiskForecast, fit_series

log = logging.getLogger(__name__)

CACHE_ENV = "HAMRL_CACHE"
FIT_TIMEOUT_S = 300.0  # the child's fit takes about a second
FILE_SOURCES = ("mooloolaba", "ndbc")  # the sources read from a data file (``sim.waves``)
_CODE = ("sim/risk.py", "sim/waves.py", "sim/values/forecast.py")  # what a fit runs


def cache_dir() -> Path:
    env = os.environ.get(CACHE_ENV)
    return Path(env) if env else Path(tempfile.gettempdir()) / f"hamrl-{os.getuid()}"


def fit_key(rc: RiskConfig, history: int, horizon: int, shift: float) -> str:
    """A digest of everything ``RiskForecast(fit_series(rc), ...)`` depends on."""
    from sim.waves import resolve

    root = Path(__file__).resolve().parents[2]
    parts: dict[str, object] = {
        "risk": dataclasses.asdict(rc),
        "fit": [history, horizon, float(shift)],
        "numpy": np.__version__,
        "code": [hashlib.sha256((root / f).read_bytes()).hexdigest() for f in _CODE],
    }
    source = rc.forecast_fit or rc.source
    if source in FILE_SOURCES:
        file = resolve(source, rc.path).resolve()
        stat = file.stat()
        parts["data"] = [str(file), stat.st_size, stat.st_mtime_ns]
    text = json.dumps(parts, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:24]


@contextlib.contextmanager
def _locked(path: Path) -> Iterator[None]:
    """An exclusive lock on ``path`` (POSIX ``flock``; none where there is no ``fcntl``)."""
    try:
        import fcntl
    except ImportError:  # not POSIX: two processes may both fit, the last one's file stays
        yield
        return
    with open(path, "a") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def _read(path: Path, shift: float) -> RiskForecast | None:
    try:
        with np.load(path, allow_pickle=False) as data:
            return RiskForecast.from_fit(data["coef"], data["sigma"], shift)
    except (OSError, KeyError, ValueError) as exc:
        if path.exists():
            log.warning("refitting the risk forecast: %s is unreadable (%s)", path, exc)
        return None


def stored_forecast(rc: RiskConfig, history: int, horizon: int, shift: float) -> RiskForecast:
    """``RiskForecast(fit_series(rc), rc.stride, history, horizon, shift)``, read from the
    cache folder; fitted there first (in a child process) where it is not yet."""
    try:
        folder = cache_dir()
        folder.mkdir(parents=True, exist_ok=True)
        path = folder / f"forecast-{fit_key(rc, history, horizon, shift)}.npz"
        got = _read(path, shift) if path.exists() else None
        if got is not None:
            return got
        with _locked(path.with_suffix(".lock")):
            got = _read(path, shift) if path.exists() else None
            if got is None:
                args = json.dumps([dataclasses.asdict(rc), history, horizon, shift, str(path)])
                subprocess.run([sys.executable, "-m", __name__, args], check=True,
                               timeout=FIT_TIMEOUT_S, capture_output=True)  # fmt: skip
                got = _read(path, shift)
        if got is not None:
            return got
    except (OSError, subprocess.SubprocessError) as exc:
        log.warning("fitting the risk forecast in this process: %s", exc)
    return RiskForecast(fit_series(rc), rc.stride, history, horizon, shift)


def write_fit(rc: RiskConfig, history: int, horizon: int, shift: float, path: Path) -> None:
    """Fit the forecast and write its coefficients to ``path`` (whole or not at all)."""
    fit = RiskForecast(fit_series(rc), rc.stride, history, horizon, shift)
    tmp = path.with_name(f"{path.stem}.{os.getpid()}.tmp.npz")
    np.savez(tmp, coef=fit.coef, sigma=fit.sigma)
    os.replace(tmp, path)


def main(argv: list[str]) -> int:
    """The child process: ``python -m sim.values.forecast_store '[risk, L, H, shift, path]'``."""
    risk, history, horizon, shift, path = json.loads(argv[0])
    write_fit(RiskConfig(**risk), int(history), int(horizon), float(shift), Path(path))
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
