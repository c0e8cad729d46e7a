"""Keys an older configuration had and this one does not: what each became, the one-line error a
person gets for one, and how a run's stored config (``config.toml`` of a run or model folder, a
checkpoint's) written with them is read into this version with the same meaning."""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any

from configs.errors import ConfigError
from configs.schema import parse_override
from configs.train import OWN_PPO

MERGED = {  # old key -> the key that holds it now: MAPPO reads the PPO fields of train
    "mappo.clip": "train.ppo_clip",
    "mappo.epochs": "train.ppo_epochs",
    "mappo.gae_lambda": "train.gae_lambda",
    "mappo.entropy_coef": "train.ppo_entropy_coef",
    "mappo.value_coef": "train.value_coef",
}
REMOVED: dict[str, object] = {  # old key -> the value this version always runs with
    "train.reward_scale": 1.0,
    "train.pair_score": False,
    "train.value_log": False,
    "train.value_init": 0.0,
    "train.value_warmup": 0,
    "train.dagger_steps": 0,
    "train.dagger_greedy": False,
    "train.bc_send_weight": 1.0,
    "train.bc_lr_end": 1.0,
    "maac.reward_per_agent": False,
    "maac.relative": True,
    "maac.expected_pg": True,
    "maac.type_prior": True,
    "maac.target_entropy": 0.0,
    "maac.alpha_lr": 1e-3,
    "maac.policy_lr": 0.0,
    "maac.eval_ema": 0.0,
    "maac.twin_q": False,
    "maac.cql": 0.0,
    "maac.kl": 0.0,
}
STORED_SECTIONS = ("env", "risk", "bus", "budget", "train", "maac", "mappo", "swarm", "record")
"""The tables a run's stored config holds (``dump_toml`` writes every section)."""


def _toml(value: object) -> str:
    return str(value).lower() if isinstance(value, bool) else repr(value)


def message(key: str) -> str:
    """The one-line error for the retired ``key`` (``section.field``)."""
    if key in MERGED:
        return f"{key} is now {MERGED[key]} (MAPPO reads the PPO fields of train)"
    return f"{key} was removed: this version always runs {key} = {_toml(REMOVED[key])}"


def check_overrides(overrides: Iterable[str]) -> None:
    """Raise ``ConfigError`` naming the new key for a ``--set`` of a retired one."""
    for text in overrides:
        key = ".".join(parse_override(text)[0])
        if key in MERGED or key in REMOVED:
            raise ConfigError(f"--set {message(key)}")


def upgrade(data: Mapping[str, Any]) -> dict[str, Any]:
    """``data`` in this version's keys. A run's stored config (a table for every section of
    ``STORED_SECTIONS``) is translated: a merged key moves to its new one where its learner read
    it (MAPPO), a removed key is dropped where it holds the value this version runs with (else
    the run cannot be repeated here: an error). In a config a person wrote, a retired key is a
    one-line error naming what replaced it."""
    out = {k: dict(v) if isinstance(v, Mapping) else v for k, v in data.items()}
    found = [
        f"{section}.{name}"
        for section, table in out.items()
        if isinstance(table, dict)
        for name in table
        if f"{section}.{name}" in MERGED or f"{section}.{name}" in REMOVED
    ]
    if not found:
        return out
    if not all(isinstance(out.get(s), dict) for s in STORED_SECTIONS):
        raise ConfigError(message(found[0]))
    train = out["train"]
    for key in found:
        section, name = key.split(".")
        value = out[section].pop(name)
        if key in REMOVED and value != REMOVED[key]:
            raise ConfigError(
                f"{key}={_toml(value)}: this run was trained with a setting this version no"
                f" longer has (it always runs {key} = {_toml(REMOVED[key])})"
            )
        if key in MERGED and train.get("algo") == "mappo":
            train[MERGED[key].split(".")[1]] = value
    kind = "mappo" if train.get("algo") == "mappo" else "hybrid"
    for name, own in OWN_PPO.items():  # the learner's own value is written as 0 now
        if name in train and train[name] == own[kind]:
            train[name] = type(train[name])(0)
    return out
