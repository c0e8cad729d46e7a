"""Run a swarm end to end: launch, live progress, run folder (CSV, PNG, summary.json)."""

from __future__ import annotations

import json
import logging
import sys
from pathlib import Path
from typing import Any

from agents.launch import Launcher, write_summary
from agents.preflight import check_launch
from agents.world import write_metrics
from configs.errors import ConfigError
from configs.run import RunConfig

log = logging.getLogger(__name__)


def _progress(total: int) -> Any:
    from tqdm import tqdm

    return tqdm(total=total, desc="episodes", unit="ep", file=sys.stderr, dynamic_ncols=True)


def plot_episodes(
    rows: list[dict[str, Any]], path: Path, references: dict[str, Any] | None = None
) -> None:
    """PNG of reward and completion rate per episode: the swarm's points, the references run
    in-process on the same seeds as lines."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(10, 3.6))
    eps = [int(r["episode"]) for r in rows]
    panels = (("reward", "team reward"), ("completion_rate", "completion"))
    for k, (metric, label) in enumerate(panels):
        for name, ref in (references or {}).items():
            ax[k].plot(eps, ref["per_episode"][metric], linewidth=1.2, label=name)
        values = [float(r.get(metric, float("nan"))) for r in rows]
        ax[k].plot(eps, values, "ko", markersize=4, label="swarm")
        ax[k].set(xlabel="episode", ylabel=label, title=f"{label} per episode (same seeds)")
    ax[1].set_ylim(0, 1.05)
    ax[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def references_on(cfg: RunConfig, rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Each of ``swarm.references`` run in-process on the seeds of the swarm's episodes."""
    from sim.evaluate import run_episodes
    from sim.policies import make_policy

    seeds = [int(r["seed"]) for r in rows]
    if not seeds:
        return {}
    first, last = min(seeds), max(seeds)
    out: dict[str, Any] = {}
    for name in cfg.swarm.references:
        df = run_episodes(cfg.env, cfg.risk, make_policy(name, first), last - first + 1, first)
        by_seed = df.set_index("seed")
        per = {m: [float(by_seed.loc[s, m]) for s in seeds] for m in ("reward", "completion_rate")}
        out[name] = {
            "mean_reward": sum(per["reward"]) / len(seeds),
            "mean_completion_rate": sum(per["completion_rate"]) / len(seeds),
            "per_episode": per,
        }
    return out


def compare_to_references(rows: list[dict[str, Any]], refs: dict[str, Any]) -> dict[str, Any]:
    """Ratios of the swarm's mean reward to each reference's, and to NNTM's by thirds."""
    reward = [float(r["reward"]) for r in rows]
    mean = sum(reward) / len(reward)
    ratios = {n: mean / r["mean_reward"] if r["mean_reward"] else None for n, r in refs.items()}
    out: dict[str, Any] = {"ratio_to": ratios}
    if "nntm" in refs and len(rows) >= 3:
        nntm = refs["nntm"]["per_episode"]["reward"]
        third = len(rows) // 3
        parts = {"first": slice(0, third), "last": slice(len(rows) - third, len(rows))}
        out["ratio_to_nntm_by_third"] = {
            name: sum(reward[s]) / sum(nntm[s]) if sum(nntm[s]) else None
            for name, s in parts.items()
        }
    return out


def summary_line(summary: dict[str, Any]) -> str:
    """One line: how the swarm did against the references on the same seeds."""
    refs, ratios = summary.get("reference", {}), summary.get("ratio_to", {})
    if not refs:
        return "no references were run"
    parts = [
        f"{ratios[n]:.3f}x {n} ({r['mean_reward']:.1f})"
        for n, r in refs.items()
        if ratios.get(n) is not None
    ]
    return (
        f"swarm mean reward {summary['mean_reward']:.1f} on {summary['episodes']} episodes = "
        + ", ".join(parts)
        + " on the same seeds"
    )


def _learner_counts(out: Path) -> dict[str, Any]:
    """The online learner's promotions, rejections and step counts so far (its
    ``learner.json``), if any: ``used=`` steps learnt from of those received, ``dropped=``,
    ``lag=`` p50/p99 in weights versions."""
    try:
        stats = json.loads((out / "learner.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}
    out_counts: dict[str, Any] = {
        "promoted": int(stats.get("promotions", 0)),
        "rejected": int(stats.get("rejections", 0)),
    }
    if stats.get("mode") != "simulator" and "received" in stats:
        out_counts["used"] = f"{stats.get('used', 0)}/{stats['received']}"
        out_counts["dropped"] = sum(stats.get("dropped", {}).values())
        if stats.get("lag_p50") is not None:
            out_counts["lag"] = f"{stats['lag_p50']}/{stats['lag_p99']}"
    return out_counts


def learner_summary(stats: dict[str, Any], rows: list[dict[str, Any]]) -> dict[str, Any]:
    """The learner's ``learner.json`` with the steps the world published beside its counts:
    ``published`` (from the episode rows), ``not_received`` (published, never received: the
    learner was down or a record was lost on the way)."""
    published = sum(int(r.get("steps", 0)) for r in rows)
    out = dict(stats)
    out["published"] = published
    if "received" in stats:
        out["not_received"] = published - int(stats["received"])
    return out


def initial_actor(cfg: RunConfig, path: Path) -> Path:
    """Export the actor of a freshly initialised learner (seeded by ``train.seed``)."""
    from learner.export import export_actor
    from learner.train import make_algorithm

    return export_actor(make_algorithm(cfg), path)


def check_actor_shape(cfg: RunConfig, weights: str) -> None:
    """The UAVs' actor must fit this swarm: the UAV policy every process would build
    (``agents.actor_adapter.ActorAdapter``: its shape check, its values), built once here so
    its one-line error comes before any process starts (each would otherwise fail at its
    start, again and again)."""
    from agents.uav import make_uav_policy

    make_uav_policy(cfg, "actor", weights)


def check_learner_start(cfg: RunConfig, init: str) -> None:
    """With the learner on, the actor ``init`` (.npz) it starts from must fit the network this
    config builds: a one-line error naming the parameters that differ, before any process
    starts (the learner would otherwise fail at its start and be restarted in vain)."""
    import numpy as np

    from learner.hamrl import VARIANTS, net_spec
    from learner.networks import HybridActor

    if not init.endswith(".npz") or cfg.train.algo not in VARIANTS:
        return
    with np.load(init, allow_pickle=False) as data:
        have = {k[2:]: tuple(data[k].shape) for k in data.files if k.startswith("p.")}
    actor = HybridActor(net_spec(cfg, cfg.train.algo))
    want = {k: tuple(v.shape) for k, v in actor.state_dict().items()}
    if have == want:
        return
    differ = sorted(k for k in have.keys() & want.keys() if have[k] != want[k])
    parts = [f"{k} {have[k]} not {want[k]}" for k in differ[:2]]
    parts += [f"no {k}" for k in sorted(want.keys() - have.keys())[:2]]
    parts += [f"an extra {k}" for k in sorted(have.keys() - want.keys())[:2]]
    raise ConfigError(
        f"--checkpoint {init!r} does not fit the learner this config builds ({'; '.join(parts)}):"
        " launch with the settings it was trained with (its config.toml, e.g. --set"
        " train.hidden=64, train.value_features, train.value_source) or with --no-learn"
    )


def check_replay(cfg: RunConfig, policy: str, files: list[str]) -> None:
    """``--replay`` seeds the traffic learner: a one-line error where there is none, or a file
    is missing, before any process starts."""
    if policy != "actor" or not cfg.swarm.learn:
        raise ConfigError("--replay seeds the online learner: launch an actor swarm that learns")
    if cfg.swarm.online != "traffic":
        raise ConfigError(
            f"--replay seeds the traffic learner: swarm.online={cfg.swarm.online!r} is not"
            ' allowed (use --set swarm.online="traffic")'
        )
    if cfg.train.update != "ppo":
        raise ConfigError(
            "--replay seeds the traffic learner, which trains by PPO: train.update="
            f'{cfg.train.update!r} is not allowed (use --set train.update="ppo")'
        )
    missing = [f for f in files if not Path(f).is_file()]
    if missing:
        raise ConfigError(f"--replay: no such recording {missing[0]!r}")


def resolve_checkpoint(path: str | None) -> tuple[str | None, str | None]:
    """(actor .npz, what the learner starts from) of ``--checkpoint``: an .npz, a shipped model
    folder (``models/NAME``: the learner continues from its actor) or a training run folder
    (the learner continues from its checkpoint.pt)."""
    if not path:
        return None, None
    p = Path(path)
    if p.is_dir():
        actor, ckpt = p / "actor.npz", p / "checkpoint.pt"
        if not actor.is_file():
            raise ConfigError(
                f"--checkpoint {path!r}: no actor.npz in that folder (hamrl train, make models)"
            )
        _check_swarm_actor(path, actor)
        return str(actor), str(ckpt if ckpt.is_file() else actor)
    if p.suffix != ".npz" or not p.is_file():
        raise ConfigError(
            f"--checkpoint {path!r}: expected an actor .npz, a model folder or a training run"
        )
    _check_swarm_actor(path, p)
    return str(p), str(p)


def _check_swarm_actor(path: str, actor: Path) -> None:
    """An actor the UAV processes can run: a hybrid (HAMRL, HAMA, ablations) or a flat MAPPO or
    MAAC export (``agents.flat_adapter``; no messages); one reading the ``dp_sends_all`` rule's
    values is refused here in one line."""
    from learner.runtime.flat import FlatActor
    from learner.runtime.policy import load_actor

    try:
        loaded = load_actor(actor)
    except (OSError, KeyError, ValueError) as exc:
        raise ConfigError(f"--checkpoint {path!r}: cannot read {actor}: {exc}") from None
    if isinstance(loaded, FlatActor):
        return
    if loaded.value_features and not loaded.value_local:
        raise ConfigError(
            f"--checkpoint {path!r}: this actor reads the dp_sends_all rule's values"
            ' (train.value_features, train.value_source = "rule"), which the swarm\'s UAV'
            " processes do not compute; evaluate it with hamrl eval --checkpoint"
        )


def run_swarm(
    cfg: RunConfig,
    out: Path,
    policy: str = "nntm",
    weights: str | None = None,
    record: bool = True,
    learner_init: str | None = None,
    view_port: int | None = None,
    learner_replay: list[str] | None = None,
) -> dict[str, Any]:
    """Launch the swarm, show progress, and write the run folder; return the summary.

    ``view_port``: also start ``hamrl view`` on this port (0 = a free one) beside the swarm."""
    check_launch(cfg)  # sizes, ports, a live run: before anything is started or exported
    if learner_replay:
        check_replay(cfg, policy, learner_replay)
    if policy == "actor" and weights:
        check_actor_shape(cfg, weights)
        from agents.flat_adapter import is_flat

        if cfg.swarm.learn and is_flat(weights):
            raise ConfigError(
                f"--checkpoint {weights!r}: a MAPPO or MAAC actor runs in the swarm with"
                " --no-learn only (the online learner trains the hybrid actors)"
            )
    if policy == "actor" and cfg.swarm.learn and learner_init:
        check_learner_start(cfg, learner_init)
    if policy == "actor" and (cfg.swarm.learn or not weights):
        from agents.learner_proc import ONLINE_ALGOS

        if cfg.train.algo not in ONLINE_ALGOS:
            raise ConfigError(
                f"train.algo={cfg.train.algo!r} cannot act or learn in the swarm: expected one of "
                f"{', '.join(ONLINE_ALGOS)} (or --policy nntm)"
            )
    out.mkdir(parents=True, exist_ok=True)
    if policy == "actor" and not weights:
        weights = str(initial_actor(cfg, out / "initial_actor.npz"))
    bar = _progress(cfg.swarm.episodes)

    def on_episode(row: dict[str, Any]) -> None:
        bar.update(1)
        bar.set_postfix(
            reward=f"{row.get('reward', 0):.1f}",
            completion=f"{row.get('completion_rate', 0):.2f}",
            steps_s=f"{row.get('steps_per_s', 0):.1f}",
            missed=int(row.get("missed_actions", 0)),
            intra_Bps=f"{row.get('intra_bytes_per_s', 0):.0f}",
            inter_Bps=f"{row.get('inter_bytes_per_s', 0):.0f}",
            skipped=int(row.get("skipped_msgs", 0)),
            restarts=int(row.get("restarts", 0)),
            **_learner_counts(out),
        )

    if policy != "actor" and cfg.swarm.learn:
        import dataclasses

        cfg = dataclasses.replace(cfg, swarm=dataclasses.replace(cfg.swarm, learn=False))
    launcher = Launcher(
        cfg,
        out,
        policy=policy,
        weights=weights,
        record=record,
        learner_init=learner_init,
        learner_replay=learner_replay or [],
        on_episode=on_episode,
        view_port=view_port,
    )
    result = launcher.run()
    bar.close()
    extra: dict[str, Any] = {"policy": policy, "n_uavs": cfg.env.n_uavs}
    if result.episodes:
        write_metrics(out / "metrics.csv", result.episodes)
        refs = references_on(cfg, result.episodes)
        try:
            plot_episodes(result.episodes, out / "episodes.png", refs)
        except OSError as exc:  # a full disk or a file-size limit: the run's data is kept
            log.warning("episodes.png not written: %s", exc)
            extra["episodes_png_error"] = str(exc)
        if refs:
            extra["reference"] = {
                n: {k: v for k, v in r.items() if k != "per_episode"} for n, r in refs.items()
            }
            extra |= compare_to_references(result.episodes, refs)
    stats = out / "learner.json"
    if stats.is_file():
        extra["learner"] = learner_summary(
            json.loads(stats.read_text(encoding="utf-8")), result.episodes
        )
    path = write_summary(result, extra)
    return dict(json.loads(path.read_text()))
