"""What a ``camera.source`` string is, read in one place (edge.capture)."""

from pathlib import Path

from edge.capture import is_sim_source, source_comes_back


def test_which_sources_are_simulated_and_which_are_reopened(tmp_path: Path) -> None:
    video = tmp_path / "run.mp4"
    video.write_bytes(b"")
    assert is_sim_source("sim:default") and is_sim_source("sim:") and not is_sim_source("/dev/video0")
    assert not source_comes_back("sim:default")
    assert not source_comes_back(str(tmp_path)) and not source_comes_back(str(video))  # ended is ended
    assert source_comes_back("/dev/video0") and source_comes_back("rtsp://cam/stream")
    assert source_comes_back("0")
