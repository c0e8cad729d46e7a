"""The environment risk series v_t: wave data loaders, normalisation, and the synthetic default."""

from __future__ import annotations

import numpy as np

from sim.config import RiskConfig

# Calibration of the synthetic series (see docs/model.md): log(Hs) follows an AR(1) process at
# 30-minute resolution with the real series' lag-1 autocorrelation, on top of a slow seasonal swing.
SYNTH_LOG_MEAN = 0.05
SYNTH_LOG_STD = 0.38
SYNTH_RHO = 0.995
SYNTH_SEASON_SAMPLES = 17_520  # one year of 30-minute samples
SYNTH_SEASON_AMPLITUDE = 0.15


def normalise(hs: np.ndarray) -> np.ndarray:
    """``clip((Hs - q05) / (q95 - q05), 0, 1)`` over the whole series (MODEL.md)."""
    q05, q95 = np.quantile(hs, [0.05, 0.95])
    span = max(float(q95 - q05), 1e-9)
    return np.clip((hs - q05) / span, 0.0, 1.0)


def synthetic_hs(length: int, seed: int) -> np.ndarray:
    """A wave-like significant-height series (metres) at 30-minute resolution."""
    from scipy.signal import lfilter

    rng = np.random.default_rng(seed)
    innovations = rng.standard_normal(length) * SYNTH_LOG_STD * np.sqrt(1.0 - SYNTH_RHO**2)
    innovations[0] = rng.standard_normal() * SYNTH_LOG_STD  # start in the stationary law
    x = lfilter([1.0], [1.0, -SYNTH_RHO], innovations)  # x_t = rho * x_{t-1} + e_t
    season = SYNTH_SEASON_AMPLITUDE * np.sin(2 * np.pi * np.arange(length) / SYNTH_SEASON_SAMPLES)
    return np.exp(SYNTH_LOG_MEAN + x + season)


def risk_series(cfg: RiskConfig) -> np.ndarray:
    """The normalised risk series in [0, 1] at the data's own resolution (before the stride)."""
    match cfg.source:
        case "synthetic":
            return normalise(synthetic_hs(cfg.synthetic_length, cfg.synthetic_seed))
        case "constant":
            return np.full(cfg.synthetic_length, cfg.constant)
        case "mooloolaba" | "ndbc":
            from sim.waves import load_hs

            return normalise(load_hs(cfg.source, cfg.path))
        case _:
            raise ValueError(f"unknown {cfg.source=}")
