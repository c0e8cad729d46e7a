"""The recorder on a full disk: it stops writing cleanly, its file reads, the loss is counted.

Two ways to run out of room: ``RLIMIT_FSIZE`` in the recorder's process (any user; writes fail
with EFBIG) and, as root, a 256 KiB tmpfs (ENOSPC). In both the recorder keeps running until it
is stopped, the file ends at its last flush with the counts as metadata (or at least at a chunk
boundary that ``recover`` reads), and ``received == written + dropped + unwritten``. A launched
swarm whose recording cannot grow still runs every episode.
"""

from __future__ import annotations

import contextlib
import csv
import json
import os
import shutil
import signal
import subprocess
from collections.abc import Iterator
from pathlib import Path

import pytest
from replay_fixtures import Router, fixture, kill, python, start

from replay.reader import McapLog
from replay.recover import recover
from replay.sink import STATS_TOPIC

RUN = "diskfull"
LIMIT = 128 * 1024
ROOT = Path(__file__).resolve().parent.parent

# an interpreter whose files may not grow past argv[1] bytes, running `hamrl argv[2:]`
LIMITED = (
    "import resource, sys\n"
    "limit = int(sys.argv[1])\n"
    "resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))\n"
    "from agents.cli import main\n"
    "sys.exit(main(sys.argv[2:]))\n"
)


@pytest.fixture(scope="module")
def router() -> Iterator[Router]:
    with Router() as r:
        yield r


@contextlib.contextmanager
def small_disk(path: Path, size: int) -> Iterator[Path]:
    """A tmpfs of ``size`` bytes mounted on ``path`` (root only)."""
    if os.geteuid() != 0 or shutil.which("mount") is None:
        pytest.skip("a small tmpfs needs root and mount(8); the RLIMIT_FSIZE case covers the rest")
    path.mkdir()
    done = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)], capture_output=True
    )
    if done.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {done.stderr.decode().strip()}")
    try:
        yield path
    finally:
        subprocess.run(["umount", "-l", str(path)], check=False)


def _record(router: Router, out: Path, ready: Path, limit: int | None) -> subprocess.Popen[bytes]:
    args = [
        *("record", "--run", RUN, "-o", str(out), "--connect", router.endpoint),
        *("--ready-file", str(ready), "--flush-interval", "0.1", "--json"),
    ]
    argv = python("-c", LIMITED, str(limit), *args) if limit else python("-m", "agents.cli", *args)
    proc = start(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    for _ in range(400):
        if ready.exists() or proc.poll() is not None:
            break
        with contextlib.suppress(subprocess.TimeoutExpired):
            proc.wait(0.05)
    assert ready.exists(), (
        f"recorder not ready: {proc.poll()} {proc.stderr.read() if proc.stderr else ''}"
    )
    return proc


@pytest.mark.timeout(120)
@pytest.mark.parametrize("how", ["rlimit", "tmpfs"])
def test_recorder_on_a_full_disk_stops_cleanly_and_counts_what_it_lost(
    router: Router, tmp_path: Path, how: str
) -> None:
    with contextlib.ExitStack() as stack:
        if how == "tmpfs":
            where = stack.enter_context(small_disk(tmp_path / "small", 256 * 1024))
            limit = None
        else:
            where, limit = tmp_path, LIMIT
        out, ready = where / "rec.mcap", tmp_path / "ready"
        rec = _record(router, out, ready, limit)
        # 600 step records of 1.8 kB at 250/s: about 45 kB per 0.1 s flushed chunk, so the first
        # chunk fits under the 128 kB limit even when the recorder's writer is held up for a
        # quarter second (at 1000/s, one chunk of a writer held up under load overran the limit
        # alone and nothing was written); 1.1 MB in all, well past it
        pub = start(
            fixture(
                "publish",
                "--connect",
                router.endpoint,
                "--run",
                RUN,
                "--count",
                "600",
                "--rate",
                "250",
                "--kind",
                "step",
                "--linger",
                "0.3",
            )  # fmt: skip
        )
        try:
            assert pub.wait(60) == 0, "publisher failed"
            assert rec.poll() is None, "the recorder must keep running on a full disk"
            kill(rec, signal.SIGINT)
            stdout, stderr = rec.communicate(timeout=15)
        finally:
            kill(pub)
            kill(rec)
        assert rec.returncode == 1, stderr.decode()[-3000:]
        err = stderr.decode()
        assert "Traceback" not in err, err[-3000:]
        counts = json.loads(stdout.decode().strip().splitlines()[-1])
        assert counts["unwritten"] > 0 and counts["queued"] == 0, counts
        assert counts["received"] == counts["written"] + counts["dropped"] + counts["unwritten"]
        assert f"{counts['unwritten']} received could not be written" in err, err[-3000:]
        assert out.stat().st_size <= (limit or 256 * 1024)

        log = McapLog(out)
        seqs = [m.sequence for m in log.messages() if m.topic != STATS_TOPIC]
        assert seqs == list(range(len(seqs))) and len(seqs) == counts["written"] > 0, (
            len(seqs),
            counts,
        )
        if not log.truncated:  # the footer fitted: the counts at the cut are in the file
            final = log.metadata_dict("hamrl.recorder")
            assert final is not None and int(final["unwritten"]) > 0, final
        report = recover(out, tmp_path / "fixed.mcap")
        assert report.bus_messages == len(seqs)
        assert not McapLog(tmp_path / "fixed.mcap").truncated


@pytest.mark.timeout(240)
def test_a_swarm_whose_recording_cannot_grow_runs_every_episode(tmp_path: Path) -> None:
    run_dir = tmp_path / "run"
    episodes = 6
    argv = python(
        "-c", LIMITED, str(48 * 1024), "launch", str(ROOT / "configs" / "ci.toml"),
        "--episodes", str(episodes), "--policy", "nntm", "--no-learn", "--out", str(run_dir),
        "--set", "record.flush_interval_s=0.1",
    )  # fmt: skip
    done = subprocess.run(argv, cwd=ROOT, capture_output=True, text=True, timeout=220)
    assert done.returncode == 0, done.stderr[-3000:]
    with (run_dir / "metrics.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == episodes and all(int(r["missed_actions"]) == 0 for r in rows), rows
    recorder_log = (run_dir / "logs" / "recorder.log").read_text()
    assert "could not be written" in recorder_log, recorder_log[-2000:]
    assert "Traceback" not in recorder_log, recorder_log[-2000:]
    report = recover(run_dir / "traffic.mcap", tmp_path / "fixed.mcap")
    assert report.bus_messages > 0
