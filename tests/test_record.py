"""`uds record`: the camera and the telemetry recorded while a pilot flies, against the fake PX4 over UDP."""

from __future__ import annotations

import asyncio
import json
import threading
from dataclasses import replace
from pathlib import Path

import pytest

from app.field.record import record_manual
from app.flight.config import parse_config

pytestmark = pytest.mark.e2e


def test_a_recording_of_a_piloted_flight_never_commands_the_vehicle(tmp_path: Path) -> None:
    from sim_bridge.px4.camera_stream import StreamedCamera
    from sim_bridge.px4.fake_px4 import FakePx4
    from sim_bridge.world.tracks import load_track
    from sim_bridge.world.vehicle import SimVehicle

    vehicle = SimVehicle(load_track("paper"), seed=3, time_limit_s=60.0)
    fake = FakePx4(vehicle, "udpin://127.0.0.1:0").open()
    camera = StreamedCamera(fake, 0, "none", 3, camera_hz=30.0)
    halt = threading.Event()
    thread = threading.Thread(target=fake.run_forever, args=(halt,), daemon=True)
    thread.start()
    try:
        cfg = parse_config({"link": {"connect_timeout_s": 10.0}})
        cfg = replace(cfg, link=replace(cfg.link, url=fake.client_url), camera=replace(cfg.camera, source=camera.url))
        out = tmp_path / "manual.rec"
        result = asyncio.run(asyncio.wait_for(record_manual(cfg, out, seconds=2.0), timeout=60.0))
        snap = fake.snapshot()
    finally:
        halt.set()
        thread.join(timeout=5.0)
        camera.close()
        fake.close()
    assert result.ended == "time" and 1.9 <= result.seconds < 3.0
    assert 25 <= result.ticks <= 35 and result.telemetry_samples >= 80  # 15 Hz and 50 Hz for 2 s
    assert result.frames_written >= 20 and result.frames_dropped == 0
    assert not snap.armed and snap.mode.name != "OFFBOARD"  # recorded, never commanded
    ticks = [json.loads(line) for line in (out / "ticks.jsonl").read_text().splitlines()]
    assert len(ticks) == result.ticks and {t["phase"] for t in ticks} == {"manual"}
    assert sum(t["frame_seq"] is not None for t in ticks) >= result.ticks - 2
    assert len(list((out / "frames").glob("*.png"))) == result.frames_written
    meta = json.loads((out / "meta.json").read_text())
    assert meta["format"] == "uds-recording" and meta["planner"] == "manual"
