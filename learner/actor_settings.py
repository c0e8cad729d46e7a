"""What an exported actor needs of the config it runs under, and taking it from the actor's own.

An actor is built for one message width and one network (``learner.hamrl.net_spec``); a swarm
launched or a learner started from it must use the same. ``adopt_actor_settings`` reads them
from the ``config.toml`` beside the actor (a model folder or a training run) and from the actor
file itself (its messages' width), so a user never repeats them by hand.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from configs.run import RunConfig

ACTOR_SETTINGS = (  # what the UAVs' actor and the learner's network are built from (net_spec)
    "budget.d_msg", "train.algo", "train.hidden", "train.report_message", "train.slot_message",
    "train.value_features", "train.value_source", "train.value_gain", "train.value_clip",
)  # fmt: skip


def adopt_actor_settings(
    cfg: RunConfig, checkpoint: str | None, explicit: Sequence[str] = ()
) -> tuple[RunConfig, dict[str, object]]:
    """``cfg`` with every ``ACTOR_SETTINGS`` field taken from the config the actor
    ``checkpoint`` was trained with (``config.toml`` beside its ``actor.npz``: a model or run
    folder), except those the user set (``explicit``: ``section.field`` keys); and what changed.
    The swarm's shape is not adopted: a different one stays the actor's one-line error."""
    from configs.run import load_config
    from configs.run import replace as replace_cfg
    from learner.runtime.actor import FORMAT, NumpyActor

    if not checkpoint:
        return cfg, {}
    p = Path(checkpoint)
    source = p / "config.toml" if p.is_dir() else p.parent / "config.toml"
    changes: dict[str, dict[str, object]] = {}
    adopted: dict[str, object] = {}
    if source.is_file():
        trained = load_config(source)
        for key in ACTOR_SETTINGS:
            section, name = key.split(".")
            value = getattr(getattr(trained, section), name)
            if key not in explicit and value != getattr(getattr(cfg, section), name):
                changes.setdefault(section, {})[name] = value
                adopted[key] = value
    npz = p / "actor.npz" if p.is_dir() else p
    if npz.is_file() and "budget.d_msg" not in explicit and _format_of(npz) == str(FORMAT):
        actor = NumpyActor.load(npz)  # its messages' width is the file's, whatever it was told
        width = changes.get("budget", {}).get("d_msg", cfg.budget.d_msg)
        if actor.algo != "hamrl_nomsg" and actor.msg_dim != width:
            changes.setdefault("budget", {})["d_msg"] = actor.msg_dim
            adopted["budget.d_msg"] = actor.msg_dim
    return (replace_cfg(cfg, **changes) if changes else cfg), adopted


def _format_of(npz: Path) -> str:
    """The ``meta.format`` field of an exported actor (hybrid or flat), '' where it has none."""
    import numpy as np

    with np.load(npz, allow_pickle=False) as data:
        return str(int(data["meta.format"])) if "meta.format" in data.files else ""
