"""The recipes of every actor this project trains: the six shipped in ``models/`` and the
research variants, which stay reproducible from here without shipping their weights.

``python -m learner.ship`` (``make models``) builds the shipped ones into ``models/<name>/``;
``python -m learner.ship --only NAME --models runs/recipes`` builds any recipe, research ones
included, into another folder.
"""

from __future__ import annotations

import dataclasses


@dataclasses.dataclass(frozen=True)
class Recipe:
    """One shipped actor: config file, ``--set`` overrides, what it is."""

    config: str
    overrides: tuple[str, ...]
    note: str
    type_first: float = 0.0
    """The shipped actor's decoding (``NumpyActor.act``; 0: the argmax), chosen on validation."""
    skip_full: bool = False
    """No send to a UAV whose queue, as the agent knows it, is full (``NumpyActor.full_sends``):
    a decoding too, checked on validation."""


TYPE_FIRST_VALUES = 3.0  # paper-hamrl-values-full's decoding, chosen on validation
TYPE_FIRST_REPORT_VALUES = 2.0  # paper-hamrl-report-values: type-first 2 (0, 1, 3 below it)
TYPE_FIRST_LOCAL = 0.0  # paper-hamrl-local: the argmax (type-first 1-3 within 7 on validation)
LOCAL_VALUES = ("train.value_features=true", "train.value_source=local", "train.value_clip=100")
REPORT_VALUES = (  # the values on the leaders' messages as received, the rate annealed
    "train.value_source=reports", "train.report_message=true", "budget.d_msg=23",
    "train.lr_end=0.1",
)  # fmt: skip


def _values_recipe(
    wall_s: int, *source: str, env_steps: int = 2_000_000, algo: str = "hamrl"
) -> tuple[str, ...]:
    """The overrides of the values recipes (``paper-hamrl-values-full`` and its sources): ``algo``
    at hidden 64, PPO from scratch on ``train.value_features`` at gain 16, clip 100, no bonus,
    ``wall_s`` seconds of wall or ``env_steps``; ``source`` where the values come from and the
    rest (``train.value_source``, ...)."""
    return (
        f"train.algo={algo}", "train.hidden=64", f"train.env_steps={env_steps}",
        f"train.max_wall_s={wall_s}", "train.eval_every=16000", "train.eval_episodes=16",
        "train.value_features=true", *source, "train.value_gain=16", "train.value_clip=100",
        "train.ppo_entropy_coef=0",
    )  # fmt: skip


RECIPES: dict[str, Recipe] = {
    "demo-hamrl": Recipe(
        "configs/demo.toml",
        ("train.algo=hamrl", "train.env_steps=160000", "train.n_envs=32",
         "train.eval_every=16000", "train.eval_episodes=16"),
        "HAMRL from scratch on the demo setting (12 UAVs, 3 groups, 96 tasks); make run's actor",
        type_first=1.0,
    ),
    "paper-hamrl-values": Recipe(
        "configs/paper.toml",
        _values_recipe(1800, *REPORT_VALUES, "train.seed=2", env_steps=130_000),
        "HAMRL from scratch (PPO, no teacher) at the paper setting (50 UAVs, 10 groups, 400"
        " tasks) whose actor also reads each action's value computed from its own observation"
        " row and the leaders' messages as received (train.value_source=reports: the DP on its"
        " own queue, its mates' reports, and every other group's member valued on the report"
        " its leader's message closes with, train.report_message, budget.d_msg=23), the"
        " learning rate falling linearly to a tenth over 130k env steps (train.lr_end=0.1),"
        " 30 min wall, seed 2 (the best of seeds 0-2 on 64 unused validation episodes); runs in"
        " the swarm's UAV processes",
        type_first=TYPE_FIRST_REPORT_VALUES,
        skip_full=True,  # +5.0 on the 64 unused validation episodes (one episode changed)
    ),
    "paper-hamrl": Recipe(
        "configs/paper.toml",
        ("train.algo=hamrl", "train.hidden=64", "train.env_steps=2000000", "train.max_wall_s=1800",
         "train.eval_every=16000", "train.eval_episodes=16"),
        "HAMRL from scratch at the paper setting (50 UAVs, 10 groups, 400 tasks), 30 min wall,"
        " the paper's network without the value inputs",
        type_first=1.75,
    ),
    "paper-hamrl-warm": Recipe(
        "configs/paper.toml",
        ("train.algo=hamrl", "train.hidden=64", "train.env_steps=2000000", "train.max_wall_s=1800",
         "train.eval_every=16000", "train.eval_episodes=16", "train.bc_steps=16000",
         "train.bc_policy=nntm_horizon", "train.bc_value=false"),
        "HAMRL at the paper setting, warm-started by cloning nntm_horizon (a local rule) for 16k "
        "env steps, then PPO, 30 min wall: a labelled extension, not the paper's from-scratch row",
        type_first=1.0,
    ),
    "paper-hamrl-groups": Recipe(
        "configs/paper.toml",
        ("train.algo=hamrl", "train.hidden=64", "train.env_steps=2000000", "train.max_wall_s=1800",
         "train.eval_every=16000", "train.eval_episodes=16", "train.bc_steps=32000",
         "train.bc_policy=nntm_groups", "train.slot_message=true", "train.bc_value=false"),
        "HAMRL with the member-aware message (train.slot_message), warm-started by cloning the "
        "message rule nntm_groups for 32k env steps, then PPO, 30 min wall: a labelled extension "
        "(the cloning teaches the leaders' messages to announce their members' room)",
    ),
    "paper-hamrl-sends": Recipe(
        "configs/paper.toml",
        ("train.algo=hamrl", "train.hidden=64", "train.env_steps=2000000", "train.max_wall_s=3600",
         "train.eval_every=16000", "train.eval_episodes=16", "train.bc_steps=64000",
         "train.bc_policy=dp_sends", "train.slot_message=true", "train.bc_value=true",
         "train.bc_keep=0.5"),
        "HAMRL with the member-aware message (train.slot_message), cloning the message rule "
        "dp_sends (migrations valued by the two queues' DP) for 64k env steps with the value net "
        "fitted to its returns, then PPO with the teacher's labels of the learner's own states "
        "kept in the loss at 0.5 (train.bc_keep), 60 min wall: a labelled extension",
        type_first=0.7,
    ),
    "paper-hamrl-reports": Recipe(
        "configs/paper.toml",
        ("train.algo=hamrl", "train.hidden=96", "train.env_steps=2000000", "train.max_wall_s=6000",
         "train.eval_every=16000", "train.eval_episodes=16", "train.bc_steps=64000",
         "train.bc_policy=dp_sends_all", "train.report_message=true", "budget.d_msg=23",
         "train.bc_value=true", "train.bc_keep=0.5"),
        "HAMRL with the members' reports closing each leader's message (train.report_message,"
        " budget.d_msg=23: 8 learned values and 15 reports), hidden 96, cloning the message rule"
        " dp_sends_all for 64k env steps with the value fitted, then PPO with the teacher's labels"
        " kept at 0.5, 100 min wall: a labelled extension",
        type_first=0.7,
    ),
    "paper-hamrl-soft": Recipe(
        "configs/paper.toml",
        ("train.algo=hamrl", "train.hidden=96", "train.env_steps=2000000", "train.max_wall_s=3300",
         "train.eval_every=16000", "train.eval_episodes=16", "train.bc_steps=160000",
         "train.bc_policy=dp_sends_all", "train.report_message=true", "budget.d_msg=23",
         "train.bc_value=true", "train.bc_keep=0.5", "train.bc_soft=0.1"),
        "paper-hamrl-reports' network (the members' reports closing each leader's message,"
        " hidden 96) cloning dp_sends_all with soft targets from the rule's values"
        " (train.bc_soft=0.1) for up to 160k env steps in a 55 min wall budget (here the budget"
        " ended the cloning at 145k: no RL step), the value fitted: a labelled extension",
        type_first=1.0,
    ),
    "paper-hamrl-values-full": Recipe(
        "configs/paper.toml",
        _values_recipe(3300),
        "HAMRL from scratch (PPO, no teacher) whose actor also reads each action's value from"
        " the dp_sends_all rule's DP (train.value_features: advantages over keeping the queue,"
        " clipped at 100, slopes learnt from 0; no exploration bonus), 55 min wall: a labelled"
        " extension (engineered inputs); runs in hamrl eval, not in the swarm",
        type_first=TYPE_FIRST_VALUES,
    ),
    "paper-hamrl-local": Recipe(
        "configs/paper.toml",
        _values_recipe(3300, "train.value_source=local"),
        "HAMRL from scratch (PPO, no teacher) whose actor also reads each action's value computed"
        " from its own observation row alone (train.value_source=local, sim.values.local_values:"
        " the"
        " DP on its K smallest tasks and the rest as equal shares, its region's forecast, its"
        " mates' reports; other groups through the leaders' learnt messages), the"
        " paper-hamrl-values-full recipe otherwise, 55 min wall: a labelled extension (engineered"
        " inputs from the paper's observation); runs in the swarm's UAV processes too",
        type_first=TYPE_FIRST_LOCAL,
    ),
    "paper-hamrl-report-values": Recipe(
        "configs/paper.toml",
        _values_recipe(
            6300, *REPORT_VALUES, env_steps=330_000,
        ),  # fmt: skip
        "HAMRL from scratch (PPO, no teacher) whose actor also reads each action's value computed"
        " from its own observation row and the leaders' messages as received"
        " (train.value_source=reports, sim.values.local_values: paper-hamrl-local's values, and"
        " every"
        " other group's member valued on the report its leader's message closes with,"
        " train.report_message, budget.d_msg=23), the paper-hamrl-values-full recipe otherwise, the"
        " learning rate falling linearly to a tenth over 330k env steps (train.lr_end=0.1; 93"
        " min wall, selected at 256k): a labelled extension (engineered inputs from the paper's"
        " observation and messages); runs in the swarm's UAV processes too",
        type_first=TYPE_FIRST_REPORT_VALUES,
    ),
    "paper-hama-values": Recipe(
        "configs/paper.toml",
        _values_recipe(1800, *REPORT_VALUES, "train.seed=2", env_steps=130_000, algo="hama"),
        "HAMA (PPO, from scratch, the same trainer, credit, budget and value inputs as"
        " paper-hamrl-values: its leaders' unquantised 64 values closed by the members' reports)"
        " at the paper setting, 30 min wall, seed 2 (the best of seeds 0-2 on 64 unused validation"
        " episodes)",
        type_first=2.0,
        skip_full=True,  # +0.25 on the 64 unused validation episodes (three changed)
    ),
    "paper-hama-plain": Recipe(
        "configs/paper.toml",
        ("train.algo=hama", "train.hidden=64", "train.env_steps=2000000", "train.max_wall_s=1800",
         "train.eval_every=16000", "train.eval_episodes=16"),
        "HAMA (PPO, from scratch, the same trainer, credit and budget as paper-hamrl) at"
        " the paper setting, 30 min wall, without the value inputs",
        type_first=2.0,
    ),
    "paper-mappo": Recipe(
        "configs/paper.toml",
        ("train.algo=mappo", "train.hidden=64", "train.env_steps=4000000", "train.max_wall_s=1800",
         "train.eval_every=16000", "train.eval_episodes=16"),
        "MAPPO (agent-relative flat actor, central value, from scratch, the same credit and "
        "budget as paper-hamrl) at the paper setting, 30 min wall; sends no messages",
    ),
    "paper-maac": Recipe(
        "configs/paper.toml",
        ("train.algo=maac", "train.hidden=64", "train.env_steps=8000000", "train.max_wall_s=1500",
         "train.eval_every=16000", "train.eval_episodes=16", "train.updates_per_step=4",
         "maac.n_step=40", "maac.explore=0.1"),
        "MAAC (attention critic, discrete soft actor; agent-relative units, the exact expected"
        " policy gradient and whole-episode (40-step) critic targets, 4 updates per batched step,"
        " 10% of the training actions drawn from the type prior over standby, execute and the"
        " mates (maac.explore), from scratch, the same credit as paper-hamrl) at the paper"
        " setting, 25 min wall; sends no messages",
        type_first=2.0,
    ),
    "paper-mappo-local": Recipe(
        "configs/paper.toml",
        ("train.algo=mappo", "train.hidden=64", "train.env_steps=4000000", "train.max_wall_s=1800",
         "train.eval_every=16000", "train.eval_episodes=16", *LOCAL_VALUES, "train.value_gain=16",
         "train.seed=2"),
        "MAPPO (paper-mappo) whose actor also reads each action's value from its own observation"
        " row (train.value_features, train.value_source=local: paper-hamrl-local's inputs,"
        " learner.flat_values), 30 min wall, the best of seeds 0-2 on 64 unused validation"
        " episodes; sends no messages",
    ),
    "paper-maac-local": Recipe(
        "configs/paper.toml",
        ("train.algo=maac", "train.hidden=64", "train.env_steps=8000000", "train.max_wall_s=1800",
         "train.eval_every=16000", "train.eval_episodes=16", "train.updates_per_step=4",
         "maac.n_step=40", "maac.explore=0.1", *LOCAL_VALUES, "train.value_gain=0.25",
         "train.seed=1"),
        "MAAC (paper-maac) whose policy also reads each action's value from its own observation"
        " row (train.value_source=local; gain 0.25: at 16 its first soft policy steps saturated"
        " it), 30 min wall, the best of seeds 0-2 on 64 unused validation episodes; sends no"
        " messages",
    ),
}  # fmt: skip


SHIPPED = (
    "demo-hamrl",  # the demo setting; make run's actor
    "paper-hamrl",  # the paper's network at the paper setting, its observation only
    "paper-hamrl-values",  # HAMRL reading the report values (the headline actor)
    "paper-hama-values",  # HAMA with the same inputs, trainer and budget
    "paper-mappo",  # MAPPO, the paper's rival, no messages
    "paper-maac",  # MAAC, the paper's rival, no messages
)
"""What ``models/`` ships (``tests/test_learner_ship.py`` checks folder for folder)."""
RESEARCH = tuple(name for name in RECIPES if name not in SHIPPED)
"""Recipes kept reproducible but not shipped: ablations and variants the docs report."""
