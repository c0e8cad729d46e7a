"""Numpy-only forward pass of an exported MAPPO actor or MAAC policy: greedy legal actions.

Both are MLPs (``Linear``, ``LeakyReLU(0.01)``, ``Linear``, ``LeakyReLU``, ``Linear``) on an
agent's flat observation ``[..., D]`` in the order of ``sim.obs``, with no messages. An actor
trained with ``train.value_features`` (``learner.flat_values``) adds ``value_gain * slope[type]
* value`` of each action's value (``vfeat``, from the values' rule its metadata names). MAPPO reads
its input and writes its output in agent-relative order (``learner.mappo.relative_orders``: the
two index tables are stored in the file); MAAC adds the type-balanced prior (``maac.type_prior``)
to its flat head. Unlike the hybrids', these networks need the agent's index, not only its
observation: by default the second-to-last axis of ``obs`` is the agent axis ``N``. The
arithmetic is the torch networks' in float32.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from learner.runtime.actor import type_first_decode, value_settings  # numpy-only too

FORMAT = 2  # not the hybrid actor's 1, so a hybrid reader refuses these files in one line
ALGOS = ("mappo", "maac")
ILLEGAL_LOGIT = np.float32(-1e10)  # ``learner.policy_ops.MASKED_LOGIT``
LEAKY_SLOPE = np.float32(0.01)  # ``torch.nn.LeakyReLU``'s default


def algo_of(arrays: dict[str, np.ndarray]) -> str:
    """The ``meta.algo`` name of an exported actor's arrays ("" when it has none)."""
    if "meta.algo" not in arrays:
        return ""
    return bytes(np.asarray(arrays["meta.algo"], np.uint8)).decode()


def action_types(sizes: tuple[int, ...]) -> np.ndarray:
    """``[N, N+1]`` type of action a of agent i: 0 standby, 1 execute, 2 intra-, 3 inter-group
    migrate (as ``learner.maac.Maac._action_type``)."""
    group_of = np.repeat(np.arange(len(sizes)), sizes)
    kind = np.where(group_of[:, None] == group_of[None, :], 2, 3)
    np.fill_diagonal(kind, 1)
    return np.concatenate([np.zeros((len(group_of), 1), np.int64), kind], axis=1)


class FlatActor:
    """An exported MAPPO actor or MAAC policy; ``act`` is what a UAV or ``hamrl eval`` runs."""

    # export metadata (``meta.*`` of the ``.npz``)
    algo: str
    n_uavs: int
    n_groups: int
    sizes: tuple[int, ...]
    obs_dim: int
    n_actions: int
    hidden: int
    type_prior: bool  # MAAC's ``maac.type_prior``
    relative: bool  # MAPPO's agent-relative input columns and output units
    type_first: float  # ``act``'s type-first decoding temperature; 0: the argmax
    value_features: bool  # reads the actions' values (``train.value_features``)
    value_gain: np.float32
    value_clip: float
    value_log: bool
    value_local: bool  # ``train.value_source = "local"`` (or "local_neutral")
    value_neutral: bool

    def __init__(self, arrays: dict[str, np.ndarray]) -> None:
        meta = {k[5:]: v for k, v in arrays.items() if k.startswith("meta.")}
        if (found := int(meta.get("format", -1))) != FORMAT:
            raise ValueError(f"flat actor file format={found}; expected {FORMAT}")
        self.algo = algo_of(arrays)
        if self.algo not in ALGOS:
            raise ValueError(f"flat actor file algo={self.algo!r}; expected one of {ALGOS}")
        self.p = {k[2:]: np.asarray(v, np.float32) for k, v in arrays.items() if k.startswith("p.")}
        self.n_uavs = int(meta["n_uavs"])
        self.n_groups = int(meta["n_groups"])
        self.sizes = tuple(int(v) for v in np.asarray(meta["sizes"], np.int64))
        self.obs_dim = int(meta["obs_dim"])
        self.n_actions = int(meta["n_actions"])
        self.hidden = int(meta["hidden"])
        self.type_prior = bool(int(meta["type_prior"]))
        self.relative = bool(int(meta["relative"]))
        self.type_first = float(meta.get("type_first", 0.0))
        self.value_features = "value_slope" in self.p
        (
            self.value_gain, self.value_clip, self.value_log,
            self.value_local, self.value_neutral, _,
        ) = value_settings(meta)  # fmt: skip
        N, A, D = self.n_uavs, self.n_actions, self.obs_dim
        if sum(self.sizes) != N or len(self.sizes) != self.n_groups or A != N + 1:
            raise ValueError(
                f"flat actor file: sizes {list(self.sizes)}, n_uavs={N}, n_groups="
                f"{self.n_groups}, n_actions={A} do not agree"
            )
        # Linear layers in module order (state-dict names "0.weight", "2.weight", ...)
        order = sorted(
            (k[: -len(".weight")] for k in self.p if k.endswith(".weight")),
            key=lambda name: int(name.rsplit(".", 1)[-1]),
        )
        self.layers = [(self.p[f"{n}.weight"], self.p[f"{n}.bias"]) for n in order]
        if not self.layers or self.layers[0][0].shape[1] != D or self.layers[-1][0].shape[0] != A:
            raise ValueError(f"flat actor file: its layers do not map {D} inputs to {A} actions")
        self.action_type = action_types(self.sizes)
        if self.relative:
            self.unit_of_action = np.asarray(meta["unit_of_action"], np.int64).reshape(N, A)
            self.obs_index = np.asarray(meta["obs_index"], np.int64).reshape(N, D)

    @classmethod
    def load(cls, path: str | Path) -> FlatActor:
        """Read an ``.npz`` written by ``learner.export.export_actor`` (no pickles allowed)."""
        with np.load(Path(path), allow_pickle=False) as data:
            return cls({k: data[k] for k in data.files})

    # ------------------------------------------------------------------ forward
    def _mlp(self, x: np.ndarray) -> np.ndarray:
        last = len(self.layers) - 1
        for k, (weight, bias) in enumerate(self.layers):
            x = x @ weight.T + bias
            if k < last:
                x = np.where(x > 0, x, x * LEAKY_SLOPE)
        return x

    def _agents(self, obs: np.ndarray, agent: int | np.ndarray | None) -> np.ndarray:
        """The agent index of every row of ``obs [..., D]``, shaped ``obs.shape[:-1]``."""
        lead = obs.shape[:-1]
        if agent is None:
            if not lead or lead[-1] != self.n_uavs:
                raise ValueError(
                    f"observations of shape {obs.shape} have no agent axis of {self.n_uavs}; "
                    "pass agent= for a single agent"
                )
            return np.broadcast_to(np.arange(self.n_uavs), lead)
        return np.broadcast_to(np.asarray(agent, np.int64), lead)

    def logits(
        self,
        obs: np.ndarray,
        action_mask: np.ndarray,
        agent: int | np.ndarray | None = None,
        vfeat: np.ndarray | None = None,
    ) -> np.ndarray:
        """Masked logits ``[..., N+1]`` in absolute action order (0 standby, j + 1 UAV j) of
        observations ``obs [..., D]`` with ``action_mask [..., N+1]``; ``agent`` is the index of
        each row (default: the second-to-last axis is the agent axis); ``vfeat [..., N+1]`` the
        actions' values, for an actor that reads them (``value_features``)."""
        x = np.asarray(obs, dtype=np.float32)
        if x.shape[-1] != self.obs_dim:
            raise ValueError(
                f"observation has {x.shape[-1]} values; this actor needs {self.obs_dim}"
            )
        who = self._agents(x, agent)
        mask = np.broadcast_to(np.asarray(action_mask, bool), (*who.shape, self.n_actions))
        if self.relative:
            rel = self._mlp(np.take_along_axis(x, self.obs_index[who], axis=-1))
            out = np.take_along_axis(rel, self.unit_of_action[who], axis=-1)
        else:
            out = self._mlp(x)
        if self.type_prior:
            out = out + self.prior(mask, who)
        if self.value_features:
            if vfeat is None:
                raise ValueError("this actor reads the actions' values (train.value_features)")
            slope = self.p["value_slope"][self.action_type[who]]
            out = out + self.value_gain * slope * np.asarray(vfeat, np.float32)
        return np.where(mask, out, ILLEGAL_LOGIT).astype(np.float32)

    def prior(self, mask: np.ndarray, who: np.ndarray) -> np.ndarray:
        """``-log(#legal actions of the type)`` per action (as ``learner.maac.Maac.type_prior``)."""
        kind = self.action_type[who]  # [..., N+1]
        onehot = (kind[..., None] == np.arange(4)) & mask[..., None]
        counts = np.maximum(onehot.sum(-2), 1).astype(np.float32)
        return -np.log(np.take_along_axis(counts, kind, axis=-1))

    def act(
        self,
        obs: np.ndarray,
        action_mask: np.ndarray,
        agent: int | np.ndarray | None = None,
        vfeat: np.ndarray | None = None,
    ) -> np.ndarray:
        """Greedy legal actions ``[...]`` (0 standby, j + 1 execute/migrate to UAV j); with
        ``type_first > 0`` the type-first decoding of ``learner.runtime.actor.NumpyActor.act``."""
        logits = self.logits(obs, action_mask, agent, vfeat)
        if self.type_first <= 0:
            return np.argmax(logits, axis=-1)
        kind = self.action_type[self._agents(np.asarray(obs), agent)]
        return type_first_decode(logits, kind, self.type_first)
