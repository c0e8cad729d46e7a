"""Sweeps and model builds on Ray (``learner.cluster``, ``--ray``) on one local Ray of 2 CPUs: a
two-point sweep's rows on Ray are the rows of the same sweep in this process, float for float; a
killed point is reported while the others finish; a resumed sweep runs only the points its log
lacks; ``python -m learner.ship --ray`` writes the folder the build here writes.

Ray is the ``cluster`` extra, which ``make test`` installs: these tests need it and never skip.
"""

from __future__ import annotations

import json
import math
import os
import signal
from collections.abc import Iterator
from pathlib import Path

import pandas as pd
import pytest

from agents.cli import main as hamrl
from agents.experiments import core
from agents.experiments.points import LOG, Outcome, PointResult, read_log, run_sweep
from configs.run import load_config, replace
from learner.cluster import LOOPBACK_ENV, Task, run

ROOT = Path(__file__).resolve().parent.parent
CI = str(ROOT / "configs" / "ci.toml")


@pytest.fixture(scope="module", autouse=True)
def local_ray() -> Iterator[None]:
    """One local Ray for the module (a start costs seconds) on loopback addresses only, as
    ``--ray`` starts one; ``--ray`` joins it."""
    os.environ.setdefault(LOOPBACK_ENV, "0")
    import ray  # the cluster extra: an ImportError here fails the module, it never skips

    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    assert {n["NodeManagerAddress"] for n in ray.nodes()} == {"127.0.0.1"}
    yield
    ray.shutdown()


def two_points(out: Path, ray_address: str | None, resume: bool = False) -> Outcome:
    """HAMRL and the references at two settings of configs/ci.toml, 160 env steps per run."""
    cfg = load_config(CI)
    points = [("eta1", cfg), ("eta2", replace(cfg, env={"eta": 2.0}))]
    outcome, plan = core.run_points(cfg, points, ["hamrl"], 1, 60.0, False, out, 2, fixed=160,
                                    ray=ray_address, resume=resume)  # fmt: skip
    assert plan["env_steps_per_run"] == {"hamrl": 160}
    return outcome


def test_a_sweep_on_ray_is_the_sweep_here_to_the_last_digit(tmp_path: Path) -> None:
    here = two_points(tmp_path / "here", None)
    on_ray = two_points(tmp_path / "ray", "local")  # the Ray this module started
    assert (here.ran, on_ray.ran, on_ray.resumed, on_ray.failures) == (4, 4, 0, [])
    rows = pd.DataFrame(here.rows)
    pd.testing.assert_frame_equal(pd.DataFrame(on_ray.rows), rows, check_exact=True)
    assert set(rows["point"]) == {"eta1", "eta2"} and (rows["method"] == "hamrl").sum() == 2
    for point in ("eta1", "eta2"):  # the curve came back from the worker and was written here
        curve = f"{point}/runs/hamrl-s0/curve.csv"
        pd.testing.assert_frame_equal(
            pd.read_csv(tmp_path / "ray" / curve).drop(columns="wall_s"),
            pd.read_csv(tmp_path / "here" / curve).drop(columns="wall_s"),
            check_exact=True,
        )
    # every point's rows are in the log, under its config hash and seed, as it returned them
    logged = read_log(tmp_path / "ray" / LOG)
    assert sorted(k[1] for k in logged) == [-1, -1, 0, 0]
    back = pd.DataFrame([r for t in sorted(logged) for r in logged[t]])
    key = ["point", "method", "seed"]
    pd.testing.assert_frame_equal(
        back.sort_values(key).reset_index(drop=True),
        rows.sort_values(key).reset_index(drop=True),
        check_exact=True,
    )

    # cut off: the log lost one point; a resumed sweep runs that one and ends as the full one did
    log = tmp_path / "here" / LOG
    text = log.read_text().splitlines()
    kept = [line for line in text if not line.startswith("eta2,hamrl,")]
    assert len(kept) == len(text) - 1
    log.write_text("\n".join(kept) + "\n")
    resumed = two_points(tmp_path / "here", "local", resume=True)
    assert (resumed.ran, resumed.resumed) == (1, 3)
    pd.testing.assert_frame_equal(pd.DataFrame(resumed.rows), rows, check_exact=True)
    again = two_points(tmp_path / "here", None, resume=True)
    assert (again.ran, again.resumed) == (0, 4)


def test_a_killed_point_is_reported_and_the_others_finish() -> None:
    """A worker killed (SIGKILL) and a point that raises are failures, each named with its
    error; no retry; the other points' results all arrive."""
    tasks = [
        Task(config_hash="a", seed=0, label="killed", fn=signal.raise_signal,
             args=(signal.SIGKILL,)),
        Task(config_hash="b", seed=0, label="raises", fn=math.sqrt, args=(-1.0,)),
        *[Task(config_hash="c", seed=s, label=f"ok {s}", fn=math.sqrt, args=(float(s * s),))
          for s in range(3)],
    ]  # fmt: skip
    got: dict[str, float] = {}
    failures = run(tasks, lambda task, result: got.update({task.label: result}), "local")
    assert got == {"ok 0": 0.0, "ok 1": 1.0, "ok 2": 2.0}
    errors = {f.task.label: f.error for f in failures}
    assert set(errors) == {"killed", "raises"}, errors
    assert "math domain error" in errors["raises"] and errors["raises"].startswith("ValueError")
    assert "WorkerCrashedError" in errors["killed"] or "died" in errors["killed"], errors
    # in this process (no --ray) a point that raises is reported and the others go on too
    failures = run(tasks[1:], lambda task, result: got.update({task.label: -result}))
    assert [f.task.label for f in failures] == ["raises"] and got["ok 2"] == -2.0


def ok_point(label: str) -> PointResult:
    return [{"point": label, "seed": 0, "reward": 1.5}], {f"{label}/file.csv": [{"x": 1}]}


def bad_point(label: str) -> PointResult:
    raise RuntimeError(f"no such setting {label}")


def test_a_failed_point_leaves_the_log_without_it_and_a_resume_runs_only_it(
    tmp_path: Path,
) -> None:
    first = [Task(config_hash="h1", seed=0, label="p1", fn=ok_point, args=("p1",)),
             Task(config_hash="h2", seed=0, label="p2", fn=bad_point, args=("p2",))]  # fmt: skip
    outcome = run_sweep(first, tmp_path)
    assert outcome.ran == 1 and [f.row()["error"] for f in outcome.failures] == [
        "RuntimeError: no such setting p2"
    ]
    assert outcome.summary()["failed"][0]["label"] == "p2"
    assert list(read_log(tmp_path / LOG)) == [("h1", 0)] and (tmp_path / "p1/file.csv").is_file()
    fixed = [first[0], Task(config_hash="h2", seed=0, label="p2", fn=ok_point, args=("p2",))]
    outcome = run_sweep(fixed, tmp_path, resume=True)
    assert (outcome.ran, outcome.resumed, outcome.failures) == (1, 1, [])
    assert [r["point"] for r in outcome.rows] == ["p1", "p2"]
    assert outcome.rows[0] == {"point": "p1", "seed": 0, "reward": 1.5, "config_hash": "h1"}


def test_the_cli_sweep_on_ray_then_resumed_runs_nothing(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    common = ["experiment", "ablations", "--config", CI, "--seeds", "1", "--env-steps", "80",
              "--episodes", "1", "--set", "train.eval_episodes=1"]  # fmt: skip
    assert hamrl([*common, "--out", str(tmp_path / "here")]) == 0
    assert hamrl([*common, "--out", str(tmp_path / "ray"), "--ray"]) == 0
    first = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert (first["points_run"], first["points_resumed"], first["failed"]) == (5, 0, [])
    for name in ("ablations.csv", "ablations_runs.csv"):
        assert (tmp_path / "ray" / name).read_bytes() == (tmp_path / "here" / name).read_bytes()
    table = (tmp_path / "ray" / "ablations.csv").read_bytes()
    assert hamrl([*common, "--out", str(tmp_path / "ray"), "--ray", "--resume"]) == 0
    out = capsys.readouterr().out
    assert "resumed: 5 finished points kept, 0 to run" in out
    again = json.loads(out.strip().splitlines()[-1])
    assert (again["points_run"], again["points_resumed"]) == (0, 5)
    assert (tmp_path / "ray" / "ablations.csv").read_bytes() == table


def test_ship_on_ray_writes_the_folder_the_build_here_writes(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from learner.ship import main as ship

    tiny = ["--only", "demo-hamrl", "--set", "train.env_steps=320", "--set",
            "train.eval_every=160", "--set", "train.n_envs=2"]  # fmt: skip
    models = {where: tmp_path / where / "models" for where in ("here", "ray")}
    for where, extra in (("here", []), ("ray", ["--ray"])):
        work = tmp_path / where / "work"
        assert ship([*tiny, "--models", str(models[where]), "--work", str(work), *extra]) == 0
    folders = {where: models[where] / "demo-hamrl" for where in models}
    assert {p.name for p in folders["ray"].iterdir()} == {"actor.npz", "config.toml", "train.json"}
    for name in ("actor.npz", "config.toml"):
        assert (folders["ray"] / name).read_bytes() == (folders["here"] / name).read_bytes()
    records = {w: json.loads((f / "train.json").read_text()) for w, f in folders.items()}
    assert records["ray"]["evaluation"]["table"] == records["here"]["evaluation"]["table"]
    assert records["ray"]["config_hash"] == records["here"]["config_hash"]
    assert records["ray"]["evaluation"]["command"].startswith(
        f"hamrl eval --checkpoint {folders['ray']}"
    )  # the folder here, not the worker's staging folder
    capsys.readouterr()
    assert ship([*tiny, "--models", str(models["ray"]), "--ray", "--resume"]) == 0
    assert "resumed: 1 built recipes kept, 0 to build" in capsys.readouterr().out


def test_a_point_on_ray_computes_on_the_blas_threads_of_the_sweep() -> None:
    """Ray starts a worker on one thread per CPU asked for; the BLAS of the process that started
    the sweep may have more, and ``horizon_dp`` at 40 UAVs sums in another order on another
    count: the worker computes on the sweep's threads, so the figures are the ones here."""
    cfg = load_config(CI, ["env.n_uavs=40", "env.n_groups=8", "env.n_tasks=400"])
    args = (cfg, 2, 2_000_000, ("horizon_dp",))
    here = core.references(*args)
    got: list[dict] = []
    task = Task(config_hash="h", seed=-1, label="horizon_dp", fn=core.references, args=args)
    assert run([task], lambda t, result: got.append(result), "local") == []
    assert got == [here]


def test_fig2_on_ray_keeps_every_run_and_a_resume_runs_none(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    args = ["experiment", "fig2", "--config", CI, "--algos", "hamrl", "--seeds", "2",
            "--budget-minutes", "0.02", "--eval-every", "200", "--episodes", "1",
            "--out", str(tmp_path), "--ray"]  # fmt: skip
    assert hamrl(args) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["seeds_per_algo"] == {"hamrl": 2} and summary["failed"] == []
    runs = pd.read_csv(tmp_path / "fig2_runs.csv", dtype={"config_hash": str})
    assert (runs["split"] == "test").sum() == 2 and runs["config_hash"].nunique() == 1
    assert hamrl([*args, "--resume"]) == 0
    assert "resumed: 2 finished runs kept, 0 to run" in capsys.readouterr().out
    again = pd.read_csv(tmp_path / "fig2_runs.csv", dtype={"config_hash": str})
    pd.testing.assert_frame_equal(again, runs)  # the log as it was: nothing ran


def test_a_head_that_does_not_answer_is_one_line(tmp_path: Path) -> None:
    """``--ray HOST:PORT`` where nothing listens: a one-line error at once, not Ray's own
    minutes-long wait (a closed loopback port, found free and released)."""
    import socket
    import subprocess
    import sys

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    done = subprocess.run(
        [sys.executable, "-m", "learner.ship", "--ray", f"127.0.0.1:{port}", "--only",
         "demo-hamrl", "--models", str(tmp_path / "m")],
        capture_output=True, text=True, cwd=ROOT, timeout=120, check=False,
    )  # fmt: skip
    assert done.returncode == 2, done.stderr
    lines = [line for line in done.stderr.splitlines() if "error" in line]
    assert len(lines) == 1 and f"127.0.0.1:{port}: no Ray head answers there" in lines[0]
    assert not (tmp_path / "m").exists()
