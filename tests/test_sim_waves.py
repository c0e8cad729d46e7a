"""The wave-data loaders on the real files, malformed files, and the synthetic calibration."""

from __future__ import annotations

from datetime import datetime, timedelta
from pathlib import Path

import numpy as np
import pytest

from configs.env import RiskConfig
from sim.errors import RiskDataError
from sim.risk import normalise, risk_series, series_stats, synthetic_hs
from sim.waves import FILES, PACKAGE_DATA, load_hs, resolve

# the unpacked files' sha256, as sim/data/SOURCES.md records them
SHA256 = {
    "mooloolaba": "d6506577bd75f26c499f52f88235a66e99eacc225d87581a39e6f3794d6b91a3",
    "ndbc": "457f14bd36fb581472081344901929c1924f8e46a477ce9044a0b03a07dcfd4a",
}


@pytest.mark.parametrize("source", sorted(FILES))
def test_the_package_carries_the_series(source: str, monkeypatch: pytest.MonkeyPatch) -> None:
    """A clone with nothing beside it reads the series from ``sim/data`` (xz-compressed)."""
    import hashlib
    import lzma

    monkeypatch.delenv("HAMRL_DATA_DIR", raising=False)
    file = resolve(source)
    assert file.parent == PACKAGE_DATA and file.name == FILES[source] + ".xz", file
    assert file.is_file(), f"{file} missing: the repository must carry its own copy"
    with lzma.open(file) as f:
        assert hashlib.sha256(f.read()).hexdigest() == SHA256[source]
    assert (PACKAGE_DATA / "SOURCES.md").read_text().count(FILES[source]) >= 1


def slot(t: datetime, start: datetime = datetime(2017, 1, 1, 1, 0)) -> int:
    return int((t - start) / timedelta(minutes=30))


def test_mooloolaba_real_file() -> None:
    hs = load_hs("mooloolaba")
    assert hs.shape == (43_726,) and np.isfinite(hs).all() and (hs > 0).all()
    assert hs[0] == 0.763  # 01/01/2017 01:00
    # the out-of-place row "8/30/2017 6:30" lands at its own time
    assert hs[slot(datetime(2017, 8, 30, 6, 30))] == 0.993
    # "7/25/2017 23:00,-99.9" carries 22:30's value forward
    assert hs[slot(datetime(2017, 7, 25, 23, 0))] == 0.558
    assert hs[slot(datetime(2017, 7, 26, 0, 0))] == 0.587
    # 2019 is day-first: "13/01/2019 11:30,1.669"
    assert hs[slot(datetime(2019, 1, 13, 11, 30))] == 1.669
    assert hs[-1] == 1.926  # 30/06/2019 23:30


def test_ndbc_real_file() -> None:
    hs = load_hs("ndbc")
    assert hs.shape == (366 * 24,) and np.isfinite(hs).all()
    assert hs[0] == 0.2845 and hs[3] == 0.3023


def test_synthetic_matches_real_statistics() -> None:
    real = series_stats(risk_series(RiskConfig(source="mooloolaba")))
    synth = series_stats(risk_series(RiskConfig(source="synthetic")))
    for key, tol in {"mean": 0.03, "std": 0.03, "below_half": 0.04, "ac1": 0.01, "ac6": 0.03,
                     "ac48": 0.08, "step_ac1": 0.03}.items():  # fmt: skip
        assert abs(real[key] - synth[key]) < tol, (key, real[key], synth[key])


def test_normalised_series_in_unit_interval() -> None:
    v = normalise(synthetic_hs(5000, 1))
    assert v.min() == 0.0 and v.max() == 1.0
    assert 0.04 < (v == 0).mean() < 0.06  # q05 maps to 0


def write(tmp_path: Path, text: str, name: str = "w.csv") -> str:
    p = tmp_path / name
    p.write_text(text)
    return str(p)


GOOD = "Date/Time,Hs,Hmax\n1/1/2017 0:00,1.0,2\n1/1/2017 0:30,-99.9,2\n1/1/2017 1:00,1.5,2\n"


def test_loader_small_file_and_carry_forward(tmp_path: Path) -> None:
    hs = load_hs("mooloolaba", write(tmp_path, GOOD))
    assert hs.tolist() == [1.0, 1.0, 1.5]


def test_loader_accepts_a_folder(tmp_path: Path) -> None:
    write(tmp_path, GOOD, FILES["mooloolaba"])
    assert load_hs("mooloolaba", str(tmp_path)).size == 3


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("Date,Wave\n1/1/2017 0:00,1.0\n", "line 1: header"),
        ("Date/Time,Hs\n1/1/2017 0:00,1.0\n1/45/2017 0:30,1.0\n", "line 3: date"),
        ("Date/Time,Hs\n1/1/2017 0:00,abc\n", "line 2: Hs 'abc' is not a number"),
        ("Date/Time,Hs\n1/1/2017 0:00,-3\n", "line 2: Hs -3.0 is negative"),
        ("Date/Time,Hs\n1/1/2017 0:00\n", "line 2: expected"),
        ("Date/Time,Hs\n1/1/2017 0:00,-99.9\n", "every Hs value is missing"),
    ],
)
def test_malformed_mooloolaba(tmp_path: Path, text: str, match: str) -> None:
    path = write(tmp_path, text)
    with pytest.raises(RiskDataError, match=match) as err:
        load_hs("mooloolaba", path)
    assert path in str(err.value)


def test_malformed_ndbc(tmp_path: Path) -> None:
    text = "time (YYYY-MM-DD-HH); hs; tz\n1996-01-01-00; 0.3; 4\n1996-13-01; 1; 2\n"
    path = write(tmp_path, text, "n.txt")
    with pytest.raises(RiskDataError, match="line 3: time '1996-13-01'"):
        load_hs("ndbc", path)


def test_missing_file_is_a_clear_error(tmp_path: Path) -> None:
    with pytest.raises(RiskDataError, match="file not found"):
        load_hs("ndbc", str(tmp_path / "absent.txt"))
