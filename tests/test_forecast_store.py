"""``sim.values.forecast_store``: a fit kept on disk is the fit made in the process, bit for bit."""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest

from configs.run import load_config
from sim.values import forecast_store
from sim.values.forecast import RiskForecast, fit_series
from sim.values.forecast_store import CACHE_ENV, stored_forecast

PAPER = load_config("configs/paper.toml")  # the wave data, read from its file
SHIFT = 0.25


def _fit_here() -> RiskForecast:
    rc, env = PAPER.risk, PAPER.env
    return RiskForecast(fit_series(rc), rc.stride, env.risk_history, env.horizon, SHIFT)


def _same(a: RiskForecast, b: RiskForecast) -> None:
    assert a.coef.tobytes() == b.coef.tobytes() and a.sigma.tobytes() == b.sigma.tobytes()
    assert (a.history, a.horizon, a.shift) == (b.history, b.horizon, b.shift)


def test_stored_fit_is_the_fit_and_is_read_back(tmp_path: Path, monkeypatch: pytest.MonkeyPatch
                                                ) -> None:  # fmt: skip
    monkeypatch.setenv(CACHE_ENV, str(tmp_path))
    env = PAPER.env
    first = stored_forecast(PAPER.risk, env.risk_history, env.horizon, SHIFT)
    _same(first, _fit_here())
    files = list(tmp_path.glob("forecast-*.npz"))
    assert len(files) == 1, f"one fit file expected in the cache, found {files}"

    def no_child(*args: object, **kwargs: object) -> None:
        raise AssertionError("a stored fit was fitted again")

    monkeypatch.setattr(subprocess, "run", no_child)
    _same(stored_forecast(PAPER.risk, env.risk_history, env.horizon, SHIFT), first)


def test_a_damaged_or_unwritable_cache_falls_back_to_the_fit(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv(CACHE_ENV, str(tmp_path))
    env = PAPER.env
    key = forecast_store.fit_key(PAPER.risk, env.risk_history, env.horizon, SHIFT)
    (tmp_path / f"forecast-{key}.npz").write_bytes(b"not a fit")
    _same(stored_forecast(PAPER.risk, env.risk_history, env.horizon, SHIFT), _fit_here())
    blocked = tmp_path / "a file"
    blocked.write_text("")
    monkeypatch.setenv(CACHE_ENV, str(blocked / "cache"))  # under a file: cannot be made
    _same(stored_forecast(PAPER.risk, env.risk_history, env.horizon, SHIFT), _fit_here())


def test_the_key_follows_what_the_fit_reads() -> None:
    env, rc = PAPER.env, PAPER.risk
    key = forecast_store.fit_key(rc, env.risk_history, env.horizon, SHIFT)
    assert key == forecast_store.fit_key(rc, env.risk_history, env.horizon, SHIFT)
    assert key != forecast_store.fit_key(rc, env.risk_history, env.horizon, 0.0)
    assert key != forecast_store.fit_key(rc, env.risk_history - 1, env.horizon, SHIFT)
    ci = load_config("configs/ci.toml").risk
    assert key != forecast_store.fit_key(ci, env.risk_history, env.horizon, SHIFT)
