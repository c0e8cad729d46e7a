"""A launch refuses up front, in one line, what cannot run: sizes, memory, files, ports in use."""

from __future__ import annotations

import resource
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from agents import preflight
from configs.errors import ConfigError
from configs.run import load_config

ROOT = Path(__file__).resolve().parent.parent
CI = ROOT / "configs" / "ci.toml"


def _launch(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "agents.cli", "launch", str(CI), "--out", str(cwd / "run"), *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )


def test_absurd_uav_count_is_one_line_and_starts_nothing(tmp_path: Path) -> None:
    done = _launch("--uavs", "100000", cwd=tmp_path)
    assert done.returncode == 2, done.stderr[-2000:]
    lines = done.stderr.strip().splitlines()
    assert "Traceback" not in done.stderr and len(lines) == 1, done.stderr[-2000:]
    assert f"at most {preflight.MAX_UAV_PROCESSES} UAV processes" in lines[0], lines[0]
    assert not (tmp_path / "run" / "logs").exists(), "nothing may start before the refusal"


def test_memory_and_open_file_limits_name_what_fits(monkeypatch: pytest.MonkeyPatch) -> None:
    cfg = load_config(CI, ["env.n_uavs=100"])
    monkeypatch.setattr(preflight, "_mem_available", lambda: 64 * 2**30)
    preflight.check_sizes(cfg)
    monkeypatch.setattr(preflight, "_mem_available", lambda: 2 * 2**30)
    with pytest.raises(ConfigError, match=r"only 2\.0 GiB is available: at most 6 UAVs"):
        preflight.check_sizes(cfg)


def test_open_file_limit_is_checked_in_a_child_with_a_low_ulimit(tmp_path: Path) -> None:
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    low = 200
    if hard != resource.RLIM_INFINITY and hard < low:
        pytest.skip(f"RLIMIT_NOFILE hard limit {hard} is below {low}")
    code = (
        "import resource, sys\n"
        f"resource.setrlimit(resource.RLIMIT_NOFILE, ({low}, {hard}))\n"
        "from agents.cli import main\n"
        f"sys.exit(main(['launch', {str(CI)!r}, '--uavs', '100', '--out', {str(tmp_path)!r}]))\n"
    )
    done = subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120
    )
    assert done.returncode == 2, done.stderr[-2000:]
    assert "open files, the limit is 200" in done.stderr and "Traceback" not in done.stderr


@pytest.mark.parametrize("how", ["router_port", "listen"])
def test_a_port_in_use_is_refused_in_one_line(tmp_path: Path, how: str) -> None:
    with socket.socket() as holder:
        holder.bind(("127.0.0.1", 0))
        holder.listen()
        port = holder.getsockname()[1]
        args = (
            ["--set", f"bus.router_port={port}"]
            if how == "router_port"
            else ["--listen", f"tcp/127.0.0.1:{port}"]
        )
        with pytest.raises(ConfigError, match="cannot be listened on"):
            preflight.check_ports(load_config(CI, _overrides(args)))
        done = _launch(*args, "--policy", "nntm", cwd=tmp_path)
    assert done.returncode == 2, done.stderr[-2000:]
    assert "Traceback" not in done.stderr, done.stderr[-2000:]
    assert f"127.0.0.1:{port} cannot be listened on" in done.stderr.strip().splitlines()[-1]


def _overrides(args: list[str]) -> list[str]:
    if args[0] == "--set":
        return [args[1]]
    return [f'bus.listen=["{args[1]}"]']


@pytest.mark.timeout(90)
def test_hand_started_uav_with_other_message_format_is_refused_in_one_line(
    tmp_path: Path,
) -> None:
    from bus.session import Router, open_session
    from configs.bus import BusConfig

    run = "join" + str(abs(hash(tmp_path)) % 10**6)
    with Router(BusConfig(), port=0) as router:
        live = load_config(CI, [f'bus.run="{run}"', f'bus.connect=["{router.endpoint}"]'])
        with open_session(live.bus, mode="client", listen=[]) as session:
            preflight.RunInfoServer(session, live)  # what the live run's launcher answers
            preflight.check_join(live, "uav")  # the same settings join
            d_msg = live.budget.d_msg + 1
            done = subprocess.run(
                [sys.executable, "-m", "agents.cli", "proc", "uav", "--config", str(CI),
                 "--uav", "0", "--connect", router.endpoint, "--mode", "client", "--run", run,
                 "--set", f"budget.d_msg={d_msg}"],
                cwd=ROOT, capture_output=True, text=True, timeout=60,
            )  # fmt: skip
    assert done.returncode == 2, done.stderr[-2000:]
    lines = [ln for ln in done.stderr.strip().splitlines() if not ln.startswith("INFO")]
    assert "Traceback" not in done.stderr and len(lines) == 1, done.stderr[-2000:]
    assert f"budget.d_msg {live.budget.d_msg} there, {d_msg} here" in lines[0], lines[0]


@pytest.mark.timeout(60)
def test_live_processes_without_a_launcher_are_named() -> None:
    from bus import keys
    from bus.session import Router, open_session
    from configs.bus import BusConfig

    with Router(BusConfig(), port=0) as router:
        cfg = load_config(CI, ['bus.run="liveonly"', f'bus.connect=["{router.endpoint}"]'])
        with open_session(cfg.bus, mode="client", listen=[]) as session:
            token = session.liveliness().declare_token(keys.alive("liveonly", "uav", "3"))
            try:
                with pytest.raises(ConfigError, match=r"already has live processes .*\(uav-3\)"):
                    preflight.check_no_live_run(cfg)
            finally:
                token.undeclare()
