import tomllib
from pathlib import Path

import pytest

from edge.cli import main as nutsedge
from edge.config import DEFAULT_TOML, Config, ConfigError, from_dict, load_config


def test_commented_default_is_the_default() -> None:
    assert from_dict(tomllib.loads(DEFAULT_TOML)) == Config()


@pytest.mark.parametrize(
    ("doc", "message"),
    [
        ({"camera": {"fps": -2}}, r"camera.fps: must be in \[0.5, 240.0\], got -2"),
        ({"camera": {"fps": "fast"}}, r"camera.fps: must be a number, got 'fast'"),
        ({"camera": {"colour": 1}}, r"camera.colour: unknown key"),
        ({"cameras": {}}, r"cameras: unknown section"),
        ({"targets": {"reach_y_m": [0.3, -0.3]}}, r"targets.reach_y_m: must be \[low, high\]"),
        ({"targets": {"reach_y_m": [1]}}, r"targets.reach_y_m: must be a list of 2 numbers"),
        ({"targets": {"min_confidence": 2}}, r"targets.min_confidence: must be in \[0, 1\]"),
        ({"link": {"mode": "laser"}}, r"link.mode: must be \"targets\" or \"relay\""),
        ({"link": {"system_id": 0}}, r"link.system_id: must be in \[1, 255\]"),
        ({"model": {"score_threshold": "high"}}, r"model.score_threshold"),
        (
            {"model": {"centre_source": "box"}},
            r"model.centre_source: must be \"mean\", \"model\", \"decoder\" or \"peak\"",
        ),
        ({"model": {"threads": True}}, r"model.threads: must be an integer"),
        ({"rerun": {"image_scale": 0}}, r"rerun.image_scale"),
        ({"run": {"max_frames": -1}}, r"run.max_frames"),
        ({"sim": {"realtime": "yes"}}, r"sim.realtime: must be true or false"),
        ({"camera": 3}, r"camera: must be a table"),
    ],
)
def test_every_error_names_the_key_and_value(doc: dict, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        from_dict(doc)


def test_file_and_overrides(tmp_path: Path) -> None:
    f = tmp_path / "c.toml"
    f.write_text('[camera]\nfps = 5\n[link]\nurl = "udpout:127.0.0.1:14550"\n')
    cfg = load_config(f, ["camera.fps=7.5", "targets.reach_y_m=[-0.2, 0.2]", "rerun.spec=off"])
    assert cfg.camera.fps == 7.5 and cfg.link.url == "udpout:127.0.0.1:14550"
    assert cfg.targets.reach_y_m == (-0.2, 0.2) and cfg.rerun.spec == "off"
    with pytest.raises(ConfigError, match=r"expected section\.key=value"):
        load_config(None, ["fps=3"])
    with pytest.raises(ConfigError, match="no such config file"):
        load_config(tmp_path / "missing.toml")
    f.write_text("[camera\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(f)


def test_config_cli(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    assert nutsedge(["config", "--default"]) == 0
    assert "[camera]" in capsys.readouterr().out
    bad = tmp_path / "bad.toml"
    bad.write_text("[camera]\nfps = 0\n")
    assert nutsedge(["config", "--check", str(bad)]) == 2
    assert "camera.fps" in capsys.readouterr().err


@pytest.mark.parametrize(
    "url",
    [
        "sim",
        "udpout:192.168.1.10:14550",
        "udpin:0.0.0.0:14550",
        "udp:127.0.0.1:14550",
        "tcp:127.0.0.1:5760",
        "tcpin:0.0.0.0:5760",
        "/dev/ttyACM0",
        "/dev/serial/by-id/usb-ArduPilot_fmuv3_1E0031-if00",
    ],
)
def test_every_accepted_link_url_form_is_valid(url: str) -> None:
    assert load_config(None, [f'link.url="{url}"']).link.url == url


@pytest.mark.parametrize(
    ("url", "why"),
    [
        ("bogus", "not a connection string"),
        ("bogus:xyz", "not a connection string"),
        ("udpout:127.0.0.1", "needs HOST:PORT"),
        ("tcp:127.0.0.1:http", r"the port must be a number in \[1, 65535\]"),
        ("udpin:0.0.0.0:0", r"the port must be a number"),
        ("/dev/ttyACM0,57600", r"a serial port is a device path .*its speed is link.baud"),
        ("ttyACM0", "not a connection string"),
    ],
)
def test_a_bad_link_url_is_refused_with_the_accepted_forms(url: str, why: str) -> None:
    with pytest.raises(
        ConfigError, match=rf"link.url: (\w+: )?{why}.*got '{url}'; accepted forms: .*udpout:HOST:PORT.*/dev/"
    ) as e:
        load_config(None, [f'link.url="{url}"'])
    assert str(e.value).count(";") >= 6, "every accepted form is listed"


def test_config_check_and_doctor_refuse_a_bogus_link_url(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    bad = tmp_path / "cart.toml"
    bad.write_text('[link]\nurl = "bogus"\n')
    assert nutsedge(["config", "--check", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "link.url" in err and "'bogus'" in err and "/dev/ttyACM0" in err and "tcp:HOST:PORT" in err
    assert nutsedge(["doctor", "--config", str(bad)]) == 2
    out = capsys.readouterr().out
    assert out.startswith("FAIL config: link.url") and "udpin:HOST:PORT" in out


def test_baud_reaches_the_config_from_run_flag_and_file(tmp_path: Path) -> None:
    from edge.cli_run import run_main

    f = tmp_path / "cart.toml"
    f.write_text('[link]\nurl = "/dev/ttyAMA0"\nbaud = 921600\n')
    assert load_config(f).link.baud == 921600
    assert Config().link.baud == 57600
    # --baud is checked like the key: a bad one stops `nutsedge run` before anything starts.
    assert run_main(["--config", str(f), "--baud", "7"]) == 2
