"""Export a trained actor (and a hybrid's message network) to a plain ``.npz`` for numpy alone."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from learner.runtime import flat as np_flat
from learner.runtime.actor import FORMAT


def value_meta(
    gain: float, clip: float, local: bool, neutral: bool, reports: bool = False
) -> dict[str, np.ndarray]:
    """The ``meta.value_*`` fields of an actor that reads the actions' values (hybrid or flat;
    ``learner.runtime.actor.value_settings`` reads them back; ``value_log`` is always 0: the
    values are read on their linear scale)."""
    flags = (("log", False), ("local", local), ("neutral", neutral), ("reports", reports))
    return {
        "meta.value_gain": np.asarray(float(gain)),
        "meta.value_clip": np.asarray(float(clip)),
        **{f"meta.value_{k}": np.asarray(int(v), dtype=np.int64) for k, v in flags},
    }


def actor_arrays(algorithm: Any) -> dict[str, np.ndarray]:
    """``meta.*`` sizes and switches plus ``p.<parameter>`` float32 arrays of the actor of a
    hybrid learner (``learner.hamrl.HybridBase``, which calls this: typed ``Any`` so that this
    module does not import the learner that imports it)."""
    spec = algorithm.spec
    meta: dict[str, Any] = {
        "format": FORMAT,
        "n_uavs": spec.n_uavs,
        "n_groups": spec.n_groups,
        "max_group": spec.max_group,
        "queue_obs": spec.queue_obs,
        "risk_history": spec.risk_history,
        "hidden": spec.hidden,
        "msg_dim": spec.msg_dim,
        "temporal": spec.temporal,
        "leader_attention": spec.leader_attention,
        "quantise": spec.quantise,
        "per_group_values": spec.per_group_values,
        "bits": algorithm.budget.bits,
    }
    out: dict[str, np.ndarray] = {
        f"meta.{k}": np.asarray(int(v), dtype=np.int64) for k, v in meta.items()
    }
    out["meta.sizes"] = np.asarray(spec.sizes, dtype=np.int64)
    if spec.value_features:  # logit += value_gain * slope_type * value (train.value_gain)
        out.update(
            value_meta(
                spec.value_gain,
                spec.value_clip,
                spec.value_local,
                spec.value_neutral,
                spec.value_reports,
            )  # fmt: skip
        )
    out["meta.algo"] = np.frombuffer(algorithm.name.encode(), dtype=np.uint8).copy()
    for name, tensor in algorithm.actor.state_dict().items():
        out[f"p.{name}"] = tensor.detach().cpu().numpy().astype(np.float32)
    return out


def flat_actor_arrays(
    algorithm: Any,
    net: Any,
    *,
    type_prior: bool = False,
    relative: dict[str, np.ndarray] | None = None,
    values: Any = None,
) -> dict[str, np.ndarray]:
    """``meta.*`` and ``p.<parameter>`` arrays of a flat MLP actor (``learner.runtime.flat``):
    MAPPO's
    actor or MAAC's policy network ``net`` (an ``nn.Sequential``), sizes from the algorithm's
    training env; ``type_prior``: MAAC's prior is added to the logits; ``relative``: MAPPO's
    index tables ``unit_of_action [N, N+1]`` and ``obs_index [N, D]``; ``values``: the value
    slopes (``learner.flat_values.FlatValues``, ``train.value_features``) or None."""
    env = algorithm.env
    meta: dict[str, Any] = {
        "format": np_flat.FORMAT,
        "n_uavs": env.N,
        "n_groups": env.M,
        "obs_dim": env.layout.flat_dim,
        "n_actions": env.n_actions,
        "hidden": algorithm.tc.hidden,
        "type_prior": type_prior,
        "relative": relative is not None,
    }
    out: dict[str, np.ndarray] = {
        f"meta.{k}": np.asarray(int(v), dtype=np.int64) for k, v in meta.items()
    }
    out["meta.sizes"] = np.asarray(env.sizes, dtype=np.int64)
    out["meta.algo"] = np.frombuffer(algorithm.name.encode(), dtype=np.uint8).copy()
    for key, value in (relative or {}).items():
        out[f"meta.{key}"] = np.asarray(value, dtype=np.int64)
    for name, tensor in net.state_dict().items():
        out[f"p.{name}"] = tensor.detach().cpu().numpy().astype(np.float32)
    if values is not None:
        out.update(values.export())
    return out


def export_actor(algorithm: Any, path: str | Path) -> Path:
    """Write ``algorithm.export_actor()`` to ``path`` (``np.savez``, no pickled objects)."""
    arrays = algorithm.export_actor()
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    with p.open("wb") as f:
        np.savez(f, **arrays)
    from learner.runtime.policy import load_actor

    load_actor(p)  # fail here, not in a UAV process or ``hamrl eval``, if it does not load back
    return p
