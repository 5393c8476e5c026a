"""The camera's way out: the app opens the simulator's camera by URL, with the code a real drone uses."""

import threading
import time

import numpy as np

from firmware_interface.camera import CameraSourceConfig, open_camera
from sim_bridge.px4.camera_stream import StreamedCamera
from sim_bridge.px4.fake_px4 import FakePx4
from sim_bridge.world.tracks import paper_track
from sim_bridge.world.vehicle import SimVehicle


def test_app_camera_reads_the_simulated_stream() -> None:
    vehicle = SimVehicle(paper_track(), seed=4)
    fake = FakePx4(vehicle, "udpin://127.0.0.1:0").open()
    cam = StreamedCamera(fake, port=0, noise="none", seed=4)
    stop = threading.Event()
    thread = threading.Thread(target=fake.run_forever, args=(stop,), daemon=True)
    thread.start()
    source = None
    try:
        # Configuration alone: the URL is all the app is told.
        source = open_camera(CameraSourceConfig(source=cam.url))
        frame = None
        deadline = time.monotonic() + 10.0
        seqs = set()
        while time.monotonic() < deadline and len(seqs) < 5:
            f = source.read_latest()
            if f is not None:
                frame = f
                seqs.add(f.seq)
            time.sleep(0.02)
        assert frame is not None and len(seqs) >= 5
        img = frame.image_rgb
        assert img.shape == (200, 200, 3) and img.dtype == np.uint8
        # On the ground facing gate 0, 6 m ahead: the red frame is in view near the image centre.
        r, g, b = (img[..., k].astype(int) for k in range(3))
        red = (r > 120) & (r > g + 50) & (r > b + 50)
        ys, xs = np.nonzero(red)
        assert red.sum() > 50
        assert 60 < xs.mean() < 140
    finally:
        if source is not None:
            source.close()
        stop.set()
        thread.join(timeout=5)
        cam.close()
        fake.close()
