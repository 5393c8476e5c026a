"""Every command in the README runs as written: each one is run here, or, where it needs hardware or hours
(the drone, training, the full benchmark), parsed by the real `uds` parser with the files it names checked.
A README command this file does not know fails the first test, so none can drift unseen."""

from __future__ import annotations

import os
import re
import shlex
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
UDS = [sys.executable, "-m", "app"]

# Needs the drone, hours of CPU, or runs the suite itself: parsed, not run.
PARSED_ONLY = {
    "make test",
    "uds bench race --noise paper --jobs 2 --out models/cards/race/paper",
    "uds data perception --product dronet --split all --styles training --out data/perception",
    "uds train dronet --data data/perception --out models/weights/styles --init models/weights/classic/dronet.pt "
    "--epochs 3 --lr 5e-4 --fp32",
    "uds train dronet --data data/perception --out models/weights --init models/weights/styles/dronet.pt "
    "--epochs 5 --lr 3e-4 --fp32",
    "uds data planner --flights 250 --seed0 900000 --gates-ahead 2 --horizon 6 --classes "
    "min-acc,min-jerk,min-jerk-stop --out data/planner",
    "uds train switcher --data data/planner --out models/weights --objective regress --label-cost time "
    "--crash-penalty 240 --classes min-acc,min-jerk,min-jerk-stop",
    "uds train novelty --data data/perception",
    # fine-tuning on a user's recorded flight (`tests/test_label_recording.py` runs the labelling and a
    # fine-tuning step on a simulated recording)
    "uds train dronet --init models/weights/dronet.pt --data data/field --out weights/field",
    "uds label recording second-flight.rec --course survey.json --out data/field2",
    "uds train covnet --data data/perception --recorded data/field2 --dronet weights/field/dronet.pt "
    "--out weights/field",
    "cp weights/field/covnet_nll.pt weights/field/covnet.pt",
    "uds export onnx --dronet weights/field/dronet.pt --covnet weights/field/covnet.pt --out-dir weights/field",
    "uds train novelty --data data/field --dronet weights/field/dronet.pt --out weights/field",
    "cp models/weights/switcher.npz weights/field/",
    "uds dry-run another-flight.mp4 --weights weights/field --out dry-run",
    # on a Ray cluster (`tests/test_jobs_flights.py` runs label flights on a local Ray)
    "ray start --head --port 6379",
    "ray start --address HEAD_IP:6379",
    "uds data planner --flights 500 --seed0 900000 --ray --out data/planner_r0",
}
RUN_LOCKSTEP = {
    "make sim",
    ".venv/bin/uds sim --planner uds --transport lockstep --track random:1000001 --noise paper --json",
}
# The field tools, run in order in one folder as a user would.
FIELD_SEQUENCE = (
    "uds data clip --out clip.avi",
    "uds dry-run clip.avi --out dry-run",
    "uds sim --planner uds --record rec --quiet",
    "uds replay rec/flight.rec",
    "uds log plot rec/flight.jsonl",
)
TWO_TERMINALS = (
    ".venv/bin/uds sitl --mavlink udpout://127.0.0.1:14540 --track paper --noise paper",
    ".venv/bin/uds fly --config systemd/uds-sitl.toml",
)


def readme_commands(doc: str = "README.md") -> list[str]:
    text = (ROOT / doc).read_text()
    out: list[str] = []
    for block in re.findall(r"```sh\n(.*?)```", text, flags=re.S):
        for line in block.splitlines():
            line = re.split(r"\s+#\s", line, maxsplit=1)[0].strip()
            if line:
                out.append(line)
    return out


def _uds_argv(command: str) -> list[str]:
    words = shlex.split(command)
    assert words[0] in ("uds", ".venv/bin/uds"), command
    return words[1:]


def test_every_readme_command_is_checked_here() -> None:
    known = PARSED_ONLY | RUN_LOCKSTEP | set(TWO_TERMINALS) | set(FIELD_SEQUENCE)
    commands = readme_commands()
    assert set(commands) == known, f"unchecked: {set(commands) - known}; gone: {known - set(commands)}"


@pytest.mark.parametrize("command", [c.split(" -- ", 1)[-1] for c in readme_commands("docs/cluster.md")
                                     if "uds " in c])
def test_the_cluster_page_commands_parse(command: str) -> None:
    from app.cli import build_parser

    args = build_parser().parse_args(_uds_argv(command))
    assert callable(args.func) and args.ray is not None
    if args.behaviour:
        assert (ROOT / args.behaviour).is_file()


@pytest.mark.parametrize("command", sorted(c for c in PARSED_ONLY if c.startswith("uds ")))
def test_a_command_that_cannot_run_here_parses(command: str) -> None:
    from app.cli import build_parser

    args = build_parser().parse_args(_uds_argv(command))
    assert callable(args.func)
    if args.command == "fly":  # the drone's config is systemd/uds.toml, copied to /etc/uds/
        from app.flight.config import load_config

        load_config(str(ROOT / "systemd" / "uds.toml"))


def _make(target: str, dry: bool) -> subprocess.CompletedProcess[str]:
    # -o: never reinstall the environment from inside a test (the stamp counts as up to date)
    cmd = ["make", "--no-print-directory", "-o", ".venv/.installed"] + (["-n"] if dry else []) + [target]
    return subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300)


def test_make_test_runs_pytest() -> None:
    out = _make("test", dry=True)
    assert out.returncode == 0 and "pytest" in out.stdout, out.stdout + out.stderr


def _lockstep_argv(command: str) -> list[str]:
    if command.startswith("make "):
        recipe = _make(command.split()[1], dry=True).stdout.strip().splitlines()[-1]
        return _uds_argv(recipe.replace(".venv/bin/uds", "uds"))
    return _uds_argv(command)


@pytest.mark.slow
@pytest.mark.parametrize("command", sorted(RUN_LOCKSTEP))
def test_a_lockstep_race_command_flies(command: str) -> None:
    import json

    if command.startswith("make ") and Path(ROOT / ".venv" / "bin" / "uds").is_file():
        out = _make(command.split()[1], dry=False)  # as written, through make
    else:
        out = subprocess.run(UDS + _lockstep_argv(command), cwd=ROOT, capture_output=True, text=True,
                             timeout=300)
    assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-2000:]
    result = json.loads(out.stdout.strip().splitlines()[-1])
    assert result["success"] and result["gates_passed"] == result["gates_total"], result


@pytest.mark.slow
def test_the_field_tools_run_in_order_as_written(tmp_path: Path) -> None:
    for command in FIELD_SEQUENCE:
        out = subprocess.run(UDS + _uds_argv(command), cwd=tmp_path, capture_output=True, text=True, timeout=300)
        assert out.returncode == 0, (command, out.stderr[-2000:])
    for made in ("clip.avi", "dry-run/frames.csv", "dry-run/annotated.mp4", "dry-run/timeline.png",
                 "dry-run/summary.json", "rec/flight.rec/meta.json", "rec/flight.png"):
        assert (tmp_path / made).is_file(), made


@pytest.mark.e2e
def test_the_two_terminal_flight_lands_and_exits_0(tmp_path: Path) -> None:
    """`uds sitl` in one terminal, `uds fly --config systemd/uds-sitl.toml` in the other: two processes, the
    MAVLink link and the MJPEG camera between them, the flight program landing on its own and the fake PX4's
    referee seeing every gate. The config names fixed ports (14540, 8554); every other test uses ephemeral
    ones."""
    from app.flight.flight_log import read_log

    sitl = subprocess.Popen(UDS + _uds_argv(TWO_TERMINALS[0]), cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, start_new_session=True)
    try:
        deadline = time.monotonic() + 60.0
        assert sitl.stdout is not None
        seen = ""
        while "camera on" not in seen and time.monotonic() < deadline and sitl.poll() is None:
            seen += sitl.stdout.readline()
        assert "camera on" in seen, seen
        fly = subprocess.run(UDS + _uds_argv(TWO_TERMINALS[1]) + ["--log-dir", str(tmp_path)], cwd=ROOT,
                             capture_output=True, text=True, timeout=240)
    finally:
        os.killpg(sitl.pid, signal.SIGINT)
        try:
            sitl_out, _ = sitl.communicate(timeout=20)
        except subprocess.TimeoutExpired:
            os.killpg(sitl.pid, signal.SIGKILL)
            sitl_out, _ = sitl.communicate()
    assert fly.returncode == 0, fly.stderr[-3000:]
    assert "landed, course_done" in fly.stderr, fly.stderr[-2000:]
    logs = list(tmp_path.glob("flight-*.jsonl"))
    assert len(logs) == 1, "one flight, one log"
    records = read_log(logs[0])
    assert records[0]["kind"] == "start" and records[-1]["kind"] == "end" and records[-1]["exit_code"] == 0
    assert sum(r["kind"] == "tick" for r in records) > 20
    assert "gates 7/7, outcome success" in seen + sitl_out, (seen + sitl_out)[-2000:]
