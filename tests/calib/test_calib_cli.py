"""`nutsedge calib ...` end to end, and the steady-view capture from a video."""

from __future__ import annotations

import warnings
from pathlib import Path

import cv2
import numpy as np
import pytest
from calib_synthetic import CHESSBOARD_PHOTOS, SyntheticViews, render_ground_view, true_camera

from calib.boards import BoardDetection, ChessboardSpec
from calib.camera_file import load_camera, save_camera
from calib.capture import SteadyViewSelector, collect_steady_views, iter_capture
from calib.cli import main
from calib.model import UncalibratedCameraWarning

BOARD_ARGS = ["--chessboard", "9x6", "--square-m", "0.03"]


def _detection(points: np.ndarray) -> BoardDetection:
    return BoardDetection(object_points_m=np.zeros((len(points), 3)), image_points_px=points)


def test_steady_selector_keeps_still_new_views_only() -> None:
    selector = SteadyViewSelector(still_frames=3, still_px=1.0, new_view_px=20.0)
    base = np.random.default_rng(0).uniform(0, 500, (54, 2))
    decisions = [
        selector.step(_detection(base)),
        selector.step(_detection(base + 0.2)),
        selector.step(_detection(base + 0.1)),  # 3 still frames: kept
        selector.step(_detection(base)),
        selector.step(_detection(base)),
        selector.step(_detection(base)),  # still, but the same view: not kept
        selector.step(_detection(base + 50)),
        selector.step(None),  # lost: the stillness count restarts
        selector.step(_detection(base + 50)),
        selector.step(_detection(base + 55)),  # moved
        selector.step(_detection(base + 55)),
        selector.step(_detection(base + 55)),  # 3 still frames of a new view: kept
        selector.step(_detection(base + 55)),
    ]
    assert [i for i, kept in enumerate(decisions) if kept] == [2, 11]


def test_video_capture_keeps_steady_views(tmp_path: Path, chessboard_views: SyntheticViews) -> None:
    path = tmp_path / "board.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*"MJPG"), 10, (640, 480), isColor=False)
    assert writer.isOpened()
    views = list(chessboard_views.images.values())[:3]
    for view in views:
        for _ in range(5):  # each view held for 5 frames
            writer.write(view)
    writer.release()
    kept, size, frames = collect_steady_views(
        iter_capture(str(path)),
        chessboard_views.board,
        max_views=10,
        # Views 0 and 2 of this set differ by a mean corner shift of ~32 px.
        selector=SteadyViewSelector(still_frames=3, still_px=0.5, new_view_px=20.0),
    )
    assert frames == 15 and size == (640, 480)
    assert list(kept) == ["frame000002", "frame000007", "frame000012"]


def test_cli_intrinsics_on_the_shared_photos(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], caplog: pytest.LogCaptureFixture
) -> None:
    if not CHESSBOARD_PHOTOS.is_dir():
        pytest.skip(f"{CHESSBOARD_PHOTOS} is absent: the real chessboard photos are not on this machine")
    out = tmp_path / "camera.yaml"
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        rc = main(
            [
                "intrinsics",
                "--images",
                str(CHESSBOARD_PHOTOS),
                "--chessboard",
                "9x6",
                "--square-m",
                "0.025",
                "-o",
                str(out),
            ]
        )
    assert rc == 0
    captured = capsys.readouterr()
    text = captured.out
    assert "RMS reprojection error" in text and "left14.jpg" in text
    # Calibrating is not running uncalibrated: no "CAMERA NOT CALIBRATED" while doing it.
    assert "NOT CALIBRATED" not in captured.err + caplog.text
    assert not [w for w in caught if issubclass(w.category, UncalibratedCameraWarning)]
    model = load_camera(out)
    assert model.intrinsics_calibrated and not model.pose_calibrated
    assert model.camera_matrix[0, 0] == pytest.approx(536.0, abs=3.0)


def test_cli_ground_show_convert_and_sensitivity(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    truth = true_camera(height_m=0.47, pitch_deg=2.0, roll_deg=0.0)
    intrinsics = save_camera(
        truth.with_pose(
            rotation_cart_from_cam=truth.rotation_cart_from_cam,
            camera_position_cart_m=[0.0, 0.0, -0.3],
            ground_z_cart_m=0.2,
            pose_calibrated=False,
        ),
        tmp_path / "intrinsics.yaml",
    )
    image = tmp_path / "ground.png"
    cv2.imwrite(str(image), render_ground_view(truth, ChessboardSpec(inner_corners_wh=(9, 6), square_m=0.03)))
    out = tmp_path / "camera.yaml"
    args = ["ground", "--camera-file", str(intrinsics), "--image", str(image), *BOARD_ARGS, "-o", str(out)]
    rc = main([*args, "--camera-x-m", "0.12", "--camera-y-m", "-0.05", "--ground-z-m", "0.2"])
    assert rc == 0
    model = load_camera(out)
    assert model.is_calibrated
    assert model.height_m == pytest.approx(0.47, abs=0.002)
    assert model.tilt_deg == pytest.approx(2.0, abs=0.2)

    assert main(["show", str(out), "--image-size", "1280x960"]) == 0
    assert "1280x960" in capsys.readouterr().out
    ros = tmp_path / "camera_info.yaml"
    assert main(["convert", str(out), str(ros), "--to", "ros"]) == 0
    back = tmp_path / "back.yaml"
    assert main(["convert", str(ros), str(back), "--to", "opencv", "--pose-from", str(out)]) == 0
    np.testing.assert_allclose(load_camera(back).camera_matrix, model.camera_matrix)
    capsys.readouterr()
    assert main(["sensitivity", str(out)]) == 0
    assert "tilt 1° forward" in capsys.readouterr().out


def test_cli_errors_are_clear_and_non_zero(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main(["intrinsics", "--images", str(empty), *BOARD_ARGS, "-o", str(tmp_path / "c.yaml")]) == 2
    assert "holds no images" in capsys.readouterr().err
    cv2.imwrite(str(empty / "blank.png"), np.full((480, 640), 128, np.uint8))
    assert main(["intrinsics", "--images", str(empty), *BOARD_ARGS, "-o", str(tmp_path / "c.yaml")]) == 2
    err = capsys.readouterr().err
    assert "found in 0 view(s)" in err and "at least 5" in err
    assert main(["show", str(tmp_path / "absent.yaml")]) == 2
    assert "no such camera file" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["intrinsics"])
