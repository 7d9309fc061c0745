from pathlib import Path

from tracker import camera_info

CONFIG = Path(__file__).resolve().parents[1] / "config"


def test_shipped_camera_files_load():
    files = sorted(CONFIG.glob("*.yaml"))
    assert files
    for f in files:
        cam = camera_info.load(f)
        assert cam.width > 0 and cam.K[0, 0] > 0
