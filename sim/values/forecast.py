"""Causal risk forecasts: the best linear prediction of v_{t+k} from the last L values.

The centralised planner (``sim.policies.planner_reward``) sees the whole future risk series. To
measure
how much of its lead over the local learners is foresight and how much is central information,
``planner_causal`` runs the same planner on a risk window whose future is replaced by a forecast
made from what the agents themselves observe: the last ``L = env.risk_history`` values of their
region, at the step's spacing (``risk.stride`` samples).

The forecast of horizon k is a least-squares regression ``v_{t+k} ~ c_k0 + sum_l c_kl v_{t-l}``
over every position of the series (``RiskForecast``), clipped to [0, 1]. It is the best
*linear* causal predictor of this form; the series' own statistics (mean reversion, the daily
swing) are in its coefficients. Each group is forecast from its own history only, so with
``risk.group_lag > 0`` the planner does not read one group's future from another's past.
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING

import numpy as np

from sim.errors import SimError
from sim.risk import risk_series

if TYPE_CHECKING:
    from configs.env import RiskConfig
    from sim.env import BatchEnv


class RiskForecast:
    """Direct multi-horizon least-squares forecasts of a risk series.

    ``coef[k]`` ([horizon + 1, history + 1]: intercept, then the oldest to the newest value)
    predicts the value k steps after the newest one; ``coef[0]`` returns the newest value.
    ``sigma[k]`` is the standard deviation of the fit's error at horizon k (0 at k = 0), and a
    forecast made with ``shift`` adds ``shift * sigma[k]``: a cautious forecast for ``shift > 0``,
    under which a DP waits less for a calm step that may not come (``dp_sends_all``).
    """

    def __init__(
        self, series: np.ndarray, stride: int, history: int, horizon: int, shift: float = 0.0
    ) -> None:
        s = np.asarray(series, dtype=float)
        L, H = history, horizon
        span = (L - 1 + H) * stride
        if len(s) <= span:
            raise SimError(
                f"risk series has {len(s)} samples; a forecast of {H} steps from {L} needs more"
                f" than {span} (stride {stride})"
            )
        p = np.arange((L - 1) * stride, len(s) - H * stride)  # the newest sample of each window
        lags = np.arange(L - 1, -1, -1) * stride  # oldest first
        X = np.concatenate([np.ones((len(p), 1)), s[p[:, None] - lags[None, :]]], axis=1)
        Y = s[p[:, None] + np.arange(1, H + 1)[None, :] * stride]  # [P, H]
        fitted, *_ = np.linalg.lstsq(X, Y, rcond=None)  # [L + 1, H]
        newest = np.zeros((1, L + 1))
        newest[0, -1] = 1.0
        self.coef = np.concatenate([newest, fitted.T], axis=0)  # [H + 1, L + 1]
        self.sigma = np.concatenate([[0.0], (Y - X @ fitted).std(axis=0)])  # [H + 1]
        self.history, self.horizon, self.shift = L, H, float(shift)

    @classmethod
    def from_fit(cls, coef: np.ndarray, sigma: np.ndarray, shift: float = 0.0) -> RiskForecast:
        """The forecast of a fit made before (``coef`` [H + 1, L + 1], ``sigma`` [H + 1], as
        ``sim.values.forecast_store`` keeps them), without the series."""
        out = cls.__new__(cls)
        out.coef, out.sigma = np.asarray(coef, dtype=float), np.asarray(sigma, dtype=float)
        H, L1 = out.coef.shape
        if out.sigma.shape != (H,) or L1 < 2:
            raise SimError(f"a forecast fit of shape {out.coef.shape} and {out.sigma.shape}")
        out.history, out.horizon, out.shift = L1 - 1, H - 1, float(shift)
        return out

    def predict(self, history: np.ndarray) -> np.ndarray:
        """[..., L] past values (oldest first) -> [..., horizon + 1] forecasts for k = 0..H."""
        h = np.asarray(history, dtype=float)
        out = self.coef[:, 0] + h @ self.coef[:, 1:].T + self.shift * self.sigma
        return np.clip(out, 0.0, 1.0)

    def window(self, risk: np.ndarray, t: np.ndarray) -> np.ndarray:
        """The risk window ``[B, M, L + T]`` as known at step ``t`` [B]: the columns up to v_t
        kept, every later one replaced by its forecast from the last L values."""
        B, M, width = risk.shape
        L = self.history
        t = np.clip(np.asarray(t, dtype=np.int64), 0, width - L)
        cols = t[:, None] + np.arange(L)[None, :]  # [B, L]: v_{t-L+1} .. v_t
        hist = np.take_along_axis(risk, np.broadcast_to(cols[:, None, :], (B, M, L)), axis=2)
        pred = self.predict(hist)  # [B, M, H + 1], k = 0 is v_t
        ahead = np.arange(width)[None, :] - (L - 1 + t)[:, None]  # [B, width] steps after t
        k = np.clip(ahead, 0, self.horizon)
        guess = np.take_along_axis(pred, np.broadcast_to(k[:, None, :], (B, M, width)), axis=2)
        return np.where((ahead > 0)[:, None, :], guess, risk)


def fit_series(rc: RiskConfig, series: np.ndarray | None = None) -> np.ndarray:
    """The series a forecast is fitted on: the one ``risk.forecast_fit`` names, else the run's
    own (``series``, or ``rc``'s when not given)."""
    if rc.forecast_fit:
        return risk_series(dataclasses.replace(rc, source=rc.forecast_fit, forecast_fit=""))
    return risk_series(rc) if series is None else series


class ForecastCache:
    """The forecast window of an env's current step, the fit made once per risk series: the
    env's own, or the one ``risk.forecast_fit`` names (same stride and history); ``shift`` as
    in ``RiskForecast``."""

    def __init__(self, shift: float = 0.0) -> None:
        self.shift = shift
        self._series: np.ndarray | None = None  # held, so ``is`` cannot match a new array
        self._forecast: RiskForecast | None = None

    def window(self, env: BatchEnv) -> np.ndarray:
        """[B, M, L + T] the risk window as each region knows it now (the future forecast)."""
        st = env.state
        assert st is not None
        if self._forecast is None or self._series is not env.series:
            rc = env.risk_cfg
            self._forecast = RiskForecast(fit_series(rc, env.series), rc.stride, env.L, env.T,
                                          self.shift)  # fmt: skip
            self._series = env.series
        return self._forecast.window(st.risk, st.t)
