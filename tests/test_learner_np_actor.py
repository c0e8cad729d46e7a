"""The exported numpy actor computes the torch actor's messages and actions (max diff < 1e-5)."""

from __future__ import annotations

import ast
from pathlib import Path

import numpy as np
import pytest
import torch

from bus.quant import roundtrip
from configs.run import load_config, replace
from learner.export import export_actor
from learner.hamrl import VARIANTS, HybridAC, gather_leaders, split_obs
from learner.runtime.actor import NumpyActor, quantise_roundtrip, type_first_decode
from sim.obs import ObsLayout

CFG = replace(load_config("configs/ci.toml"), train={"n_envs": 4, "warmup_steps": 0})
TOL = 1e-5


def test_np_actor_imports_only_numpy() -> None:
    src = Path(__file__).resolve().parent.parent / "learner" / "runtime" / "actor.py"
    names = set()
    for node in ast.walk(ast.parse(src.read_text())):
        if isinstance(node, ast.Import):
            names |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module:
            names.add(node.module.split(".")[0])
    assert names <= {"__future__", "math", "pathlib", "numpy"}, names


def test_np_actor_layout_is_sim_obs_layout() -> None:
    """The observation columns np_actor restates (it imports only numpy) are those of sim.obs."""
    from learner.runtime import actor as np_actor
    from sim import obs

    assert (np_actor.OWN_FIELDS, np_actor.MATE_FIELDS, np_actor.GROUP_FIELDS) == (
        obs.OWN_FIELDS,
        obs.MATE_FIELDS,
        obs.GROUP_FIELDS,
    ), "learner/runtime/actor.py restates the part widths of sim/obs.py: make them agree"
    assert (np_actor.MATE_IS_SELF, np_actor.GROUP_COST, np_actor.GROUP_IS_OWN) == (
        obs.MateField.IS_SELF,
        obs.GroupField.COST,
        obs.GroupField.IS_OWN,
    ), "learner/runtime/actor.py restates the columns of sim/obs.py: make them agree"
    from learner import networks

    restated = (np_actor.REPORT_FIELDS, np_actor.MATE_ALIVE, np_actor.MATE_INTRA_COST)
    wanted = (
        tuple(int(f) for f in networks.REPORT_FIELDS),
        int(obs.MateField.ALIVE),
        int(obs.MateField.INTRA_COST),
    )
    assert restated == wanted, (
        "learner/runtime/actor.py restates learner/networks.py's report columns"
    )


def test_numpy_quantiser_equals_bus_quant() -> None:
    rng = np.random.default_rng(3)
    x = rng.normal(size=(100, 8)).astype(np.float32) * 7
    for bits in (1, 3, 8, 16, 32):
        np.testing.assert_array_equal(quantise_roundtrip(x, bits), roundtrip(x, bits))


@pytest.mark.parametrize(
    ("variant", "message"),
    [(v, "learned") for v in VARIANTS]
    + [("hamrl", "slot"), ("hama", "slot"), ("hamrl", "report"), ("hama", "report")]
    + [("hamrl", "slot+report"), ("hamrl", "reports only")],
)
def test_numpy_actor_matches_torch(variant: str, message: str, tmp_path: Path) -> None:
    """``message``: the learned one, the member-aware one (slot), the members' reports closing
    it (report; with 2 learned values, or none at all: reports only)."""
    cfg = replace(
        CFG,
        train={
            "slot_message": "slot" in message,
            "report_message": "report" in message,
        },
    )
    if "report" in message:
        reports = 3 * ObsLayout.from_config(CFG.env).max_group
        cfg = replace(cfg, budget={"d_msg": reports + (0 if message == "reports only" else 2)})
    algo = HybridAC(cfg, variant)
    assert hasattr(algo.actor, "slot_dec") == ("slot" in message)
    assert hasattr(algo.actor, "rep_key") == ("report" in message)
    algo.iterate()  # a few updates so that the weights are not the initial ones
    with torch.no_grad():  # a learnt type bias, not the zero init
        algo.actor.type_bias.copy_(torch.tensor([0.3, -0.2, 0.1, -0.4]))
    actor = NumpyActor.load(export_actor(algo, tmp_path / "actor.npz"))
    env = algo.env
    obs = env.reset(11)
    for _ in range(4):
        obs, *_ = env.step(algo.act(env, obs, deterministic=False))
    B, N, M, d = env.B, env.N, env.M, algo.spec.msg_dim
    rng = np.random.default_rng(0)
    flat = obs.flat
    leader = torch.as_tensor(obs.leader)
    with torch.no_grad():
        parts = split_obs(algo.layout, torch.from_numpy(flat))
        raw, sent = algo.actor.message(gather_leaders(parts, leader), algo.budget.bits)
        # stale and missing messages: some groups hold an older message, some none at all
        held = torch.from_numpy(rng.normal(size=(B, M, d)).astype(np.float32))
        fresh = torch.from_numpy(rng.random((B, M)) < 0.6)
        msgs = torch.where(fresh[..., None], sent, held)
        avail = torch.from_numpy(rng.random((B, M)) < 0.8)
        ages = torch.from_numpy(rng.integers(0, 12, (B, M)).astype(np.float32))
        logits, _ = algo.actor(parts, msgs, avail, ages, torch.from_numpy(obs.action_mask))
    # leader half: each group's message from its leader's own observation
    lflat = flat[np.arange(B)[:, None], obs.leader]
    np_raw, np_sent = actor.leader_message(lflat)
    assert np.abs(np_raw - raw.numpy()).max() < TOL
    assert np.abs(np_sent - sent.numpy()).max() < TOL
    # action half: batch of agents, and one agent at a time
    np_msgs = msgs.numpy()[:, None]
    np_logits = actor.logits(
        flat, obs.action_mask, np_msgs, avail.numpy()[:, None], ages.numpy()[:, None]
    )
    legal = obs.action_mask
    assert np.all(np_logits[~legal] == -1e10)
    assert np.abs(np.where(legal, np_logits - logits.numpy(), 0.0)).max() < TOL
    np.testing.assert_array_equal(
        actor.act(flat, legal, np_msgs, avail.numpy()[:, None], ages.numpy()[:, None]),
        logits.argmax(-1).numpy(),
    )
    for b, i in [(0, 0), (1, N - 1), (B - 1, 2)]:
        one = actor.logits(
            flat[b, i], legal[b, i], msgs.numpy()[b], avail.numpy()[b], ages.numpy()[b]
        )
        assert np.abs(np.where(legal[b, i], one - logits.numpy()[b, i], 0.0)).max() < TOL


def test_export_file_has_no_pickles(tmp_path: Path) -> None:
    algo = HybridAC(CFG, "hamrl")
    path = export_actor(algo, tmp_path / "actor.npz")
    with np.load(path, allow_pickle=False) as data:
        assert all(data[k].dtype != object for k in data.files)
        assert int(data["meta.bits"]) == CFG.budget.bits


def test_type_first_decoding_counts_a_types_whole_mass() -> None:
    """Execute has the single largest logit, but three inter-group targets together hold more
    probability: the argmax executes, type-first sends to the best of the three; at a low
    temperature the largest logit wins again."""
    kind = np.array([0, 1, 2, 3, 3, 3])
    logits = np.array([-1e10, 2.0, 0.0, 1.6, 1.5, 1.4], np.float32)
    assert int(np.argmax(logits)) == 1
    assert int(type_first_decode(logits, kind, 1.0)) == 3
    assert int(type_first_decode(logits, kind, 0.1)) == 1
    batch = np.stack([logits, np.array([0.0, -1e10, 3.0, -1e10, 0.5, 0.4], np.float32)])
    np.testing.assert_array_equal(type_first_decode(batch, kind, 1.0), [3, 2])


def test_type_first_actor_acts_legally_and_off_is_the_argmax(tmp_path: Path) -> None:
    algo = HybridAC(CFG, "hamrl")
    path = export_actor(algo, tmp_path / "actor.npz")
    with np.load(path) as data:
        arrays = {k: data[k] for k in data.files}
    plain = NumpyActor(arrays)
    typed = NumpyActor({**arrays, "meta.type_first": np.asarray(0.7)})
    assert plain.type_first == 0.0 and typed.type_first == 0.7
    env = algo.env
    obs = env.reset(3)
    for _ in range(3):
        obs, *_ = env.step(algo.act(env, obs, deterministic=False))
    M, d = env.M, algo.spec.msg_dim
    msgs = np.zeros((env.B, 1, M, d), np.float32)
    avail = np.zeros((env.B, 1, M), bool)
    logits = plain.logits(obs.flat, obs.action_mask, msgs, avail)
    np.testing.assert_array_equal(
        plain.act(obs.flat, obs.action_mask, msgs, avail), logits.argmax(-1)
    )
    got = typed.act(obs.flat, obs.action_mask, msgs, avail)
    assert np.take_along_axis(obs.action_mask, got[..., None], -1).all()
    want = type_first_decode(logits, typed.action_kinds(typed.split(obs.flat)), 0.7)
    np.testing.assert_array_equal(got, want)
