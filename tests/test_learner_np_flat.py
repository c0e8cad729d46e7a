"""The exported MAPPO / MAAC numpy actors act as the torch networks do; ``hamrl eval`` runs them."""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from learner_conformance import check_same_actions

from agents.cli import main as hamrl
from configs.errors import ConfigError
from configs.run import load_config, replace
from configs.schema import dump_toml
from learner.base import Algorithm
from learner.export import export_actor
from learner.hybrid_ppo import HybridPPO
from learner.maac import Maac
from learner.mappo import Mappo
from learner.policy_ops import masked_logits
from learner.runtime.actor import NumpyActor, type_first_decode
from learner.runtime.flat import FlatActor, action_types
from learner.runtime.policy import NumpyPolicy, load_actor
from sim.env import BatchEnv
from sim.evaluate import run_episodes

ROOT = Path(__file__).resolve().parent.parent
CFG = replace(load_config("configs/ci.toml"), train={"n_envs": 4, "warmup_steps": 0})
TOL = 1e-5
ALGOS = ["mappo", "maac"]


def trained(name: str) -> Algorithm:
    """A learner of ``name`` after one training iteration (weights off their initial values)."""
    algo: Algorithm
    algo = Mappo(CFG) if name == "mappo" else Maac(CFG)
    algo.iterate()
    return algo


def torch_logits(algo: Algorithm, flat: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """The masked logits the learner's greedy ``act`` takes the argmax of."""
    x, m = torch.from_numpy(flat), torch.from_numpy(np.ascontiguousarray(mask))
    with torch.no_grad():
        if isinstance(algo, Mappo):
            return masked_logits(algo.policy_logits(x), m).numpy()
        assert isinstance(algo, Maac)
        return algo.policy_logits(x, m).numpy()


def test_np_flat_imports_only_numpy() -> None:
    names = set()
    for node in ast.walk(ast.parse((ROOT / "learner" / "runtime" / "flat.py").read_text())):
        if isinstance(node, ast.Import):
            names |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module:
            names.add(node.module)
    # learner.runtime.actor imports only numpy (tests/test_learner_np_actor.py)
    assert names <= {"__future__", "pathlib", "numpy", "learner.runtime.actor"}, names


@pytest.mark.parametrize("name", ALGOS)
def test_numpy_flat_actor_matches_torch(name: str, tmp_path: Path) -> None:
    algo = trained(name)
    actor = FlatActor.load(export_actor(algo, tmp_path / "actor.npz"))
    assert actor.algo == algo.name
    assert actor.type_prior == (name == "maac")
    assert actor.relative
    env = BatchEnv(CFG.env, CFG.risk, batch=6)
    obs = env.reset(11)
    for _ in range(4):  # past the first step, so that loads, queues and risk differ
        obs, *_ = env.step(algo.act(env, obs, deterministic=False))
    flat, legal = obs.flat, obs.action_mask
    want = torch_logits(algo, flat, legal)
    got = actor.logits(flat, legal)
    assert got.dtype == np.float32 and got.shape == want.shape
    assert np.all(got[~legal] == -1e10)
    assert np.abs(np.where(legal, got - want, 0.0)).max() < TOL
    greedy = algo.act(env, obs, deterministic=True)
    np.testing.assert_array_equal(actor.act(flat, legal), greedy)
    for b, i in [(0, 0), (1, env.N - 1), (5, 2)]:  # one agent at a time, by its index
        one = actor.logits(flat[b, i], legal[b, i], agent=i)
        assert np.abs(np.where(legal[b, i], one - want[b, i], 0.0)).max() < TOL
        assert int(actor.act(flat[b, i], legal[b, i], agent=i)) == greedy[b, i]
    # type-first decoding: the same agent's actions batched and one at a time, always legal
    actor.type_first = 1.5
    typed = actor.act(flat, legal)
    np.testing.assert_array_equal(typed, type_first_decode(got, actor.action_type, 1.5))
    assert np.take_along_axis(legal, typed[..., None], -1).all()
    for b, i in [(0, 0), (5, 2)]:
        assert int(actor.act(flat[b, i], legal[b, i], agent=i)) == typed[b, i]


def test_action_types_follow_the_environments_groups() -> None:
    """The table every flat learner reads (MAAC, FlatValues, FlatActor): 0 standby, 1 execute,
    2 a mate, 3 another group's member, from the environment's own ``group_of``."""
    env = BatchEnv(CFG.env, CFG.risk, batch=1)
    kind = action_types(tuple(CFG.env.sizes))
    assert kind.shape == (env.N, env.n_actions)
    g = env.group_of
    for i in range(env.N):
        assert kind[i, 0] == 0 and kind[i, 1 + i] == 1
        for j in range(env.N):
            if j != i:
                assert kind[i, 1 + j] == (2 if g[i] == g[j] else 3), (i, j)
    np.testing.assert_array_equal(Maac(CFG)._action_type.numpy(), kind)


@pytest.mark.parametrize("name", ["mappo", "maac"])
def test_numpy_policy_of_a_flat_actor_equals_torch(name: str, tmp_path: Path) -> None:
    algo = trained(name)
    actor = load_actor(export_actor(algo, tmp_path / "a.npz"))
    assert isinstance(actor, FlatActor)
    policy = NumpyPolicy(actor, CFG.budget)
    check_same_actions(algo, policy, CFG, 7)


def test_export_file_has_no_pickles_and_dispatches(tmp_path: Path) -> None:
    path = export_actor(Mappo(CFG), tmp_path / "actor.npz")
    with np.load(path, allow_pickle=False) as data:
        assert all(data[k].dtype != object for k in data.files)
        assert bytes(data["meta.algo"]).decode() == "mappo"
        assert int(data["meta.format"]) == 2 and int(data["meta.n_uavs"]) == CFG.env.n_uavs
        np.testing.assert_array_equal(data["meta.sizes"], CFG.env.sizes)
        assert {k for k in data.files if k.startswith("p.")} == {
            f"p.{k}.{w}" for k in (0, 2, 4) for w in ("weight", "bias")
        }
    hybrid = export_actor(HybridPPO(CFG, "hamrl"), tmp_path / "hybrid.npz")
    assert isinstance(load_actor(hybrid), NumpyActor)
    with pytest.raises(ValueError, match=r"format=array\(2\); expected 1"):
        NumpyActor.load(path)  # a hybrid reader (the swarm's UAVs) refuses it in one line


def test_wrong_shape_is_one_line(tmp_path: Path) -> None:
    policy = NumpyPolicy(load_actor(export_actor(Maac(CFG), tmp_path / "a.npz")), CFG.budget)
    with pytest.raises(ConfigError, match=r"trained for 6 UAVs in 2 groups .* this config has 50"):
        policy.check(50, 10, (5,) * 10)


def model_folder(algo: Algorithm, folder: Path) -> Path:
    export_actor(algo, folder / "actor.npz")
    (folder / "config.toml").write_text(dump_toml(CFG) + "\n", encoding="utf-8")
    return folder


@pytest.mark.parametrize("name", ["mappo", "maac"])
def test_hamrl_eval_runs_a_flat_actor(name: str, tmp_path: Path, capsys) -> None:
    algo = trained(name)
    folder = model_folder(algo, tmp_path / "model")
    capsys.readouterr()
    rc = hamrl(["eval", "--checkpoint", str(folder), "--episodes", "3", "--seed", "2000000",
                "--json", "--no-progress", "--out", str(tmp_path / "eval")])  # fmt: skip
    assert rc == 0
    figures = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert figures["policy"] == algo.name and figures["episodes"] == 3
    torch_df = run_episodes(CFG.env, CFG.risk, algo, 3, 2000000)
    assert abs(figures["reward"] - float(torch_df["reward"].mean())) < 1e-6
    wrong = ["--set", "env.n_uavs=8", "--no-progress", "--out", str(tmp_path / "eval")]
    rc = hamrl(["eval", "--checkpoint", str(folder / "actor.npz"), "--episodes", "1", *wrong])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1, err
    assert "trained for 6 UAVs in 2 groups of sizes [3, 3]" in err[0]
    assert "this config has 8 UAVs" in err[0]


def test_hamrl_eval_of_a_flat_actor_imports_no_torch(tmp_path: Path) -> None:
    folder = model_folder(Mappo(CFG), tmp_path / "model")
    code = (
        "import sys; from agents.cli import main; "
        f"rc = main(['eval', '--checkpoint', {str(folder)!r}, '--episodes', '1', '--no-progress', "
        f"'--out', {str(tmp_path / 'eval')!r}]); "
        "assert rc == 0, rc; "
        "print(sorted(m for m in sys.modules if m == 'torch' or m.startswith('torch.')))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120
    )
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip().splitlines()[-1] == "[]", out.stdout[-500:]


def test_the_swarm_takes_a_flat_actor_and_refuses_to_learn_on_it(tmp_path: Path) -> None:
    """A MAPPO model folder runs in the UAV processes (``agents.flat_adapter``); with the learner
    on, the launch is a one-line error before any process starts."""
    from agents.run_swarm import resolve_checkpoint, run_swarm

    folder = model_folder(trained("mappo"), tmp_path / "mappo")
    for path in (folder, folder / "actor.npz"):
        assert resolve_checkpoint(str(path))[0] == str(folder / "actor.npz")
    with pytest.raises(ConfigError, match="--no-learn only") as err:
        run_swarm(CFG, tmp_path / "run", policy="actor", weights=str(folder / "actor.npz"))
    assert "\n" not in str(err.value)
    hybrid = model_folder(HybridPPO(CFG), tmp_path / "hamrl")  # a hybrid actor passes
    assert resolve_checkpoint(str(hybrid))[0] == str(hybrid / "actor.npz")
