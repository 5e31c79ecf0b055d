"""The ``--rerun`` flag: one string picks the sink (``save:PATH`` | ``serve[:HOST][:PORT]`` |
``connect[:URL]`` | ``off`` | ``default``), parsed into a ``RerunSpec``; and the TCP probe that
tells whether a viewer is there before the worker connects to it."""

from __future__ import annotations

import socket
from dataclasses import dataclass
from pathlib import Path
from typing import Literal
from urllib.parse import urlsplit

RerunMode = Literal["save", "serve", "connect", "off"]

DEFAULT_SERVE_HOST = "127.0.0.1"
DEFAULT_PORT = 9876
DEFAULT_CONNECT_URL = f"rerun+http://127.0.0.1:{DEFAULT_PORT}/proxy"
_URL_SCHEMES = ("rerun://", "rerun+http://", "rerun+https://")

SPEC_FORMS = (
    "save:PATH (an .rrd file)",
    "serve[:HOST][:PORT] (a gRPC server, 127.0.0.1:9876 unless given)",
    "connect[:URL] (a viewer, e.g. connect:rerun+http://192.168.1.5:9876/proxy)",
    "off",
    "default (a rotating .rrd under the run directory)",
)


class RerunSpecError(ValueError):
    """A ``--rerun`` value that is none of the allowed forms; the message lists them."""


@dataclass(frozen=True, kw_only=True)
class RerunSpec:
    """Where the recording goes.

    mode: "save" (a file; ``path`` None means the default rotating file under the run
        directory), "serve" (a gRPC server on ``host``:``port``), "connect" (a viewer at ``url``),
        "off".
    """

    mode: RerunMode
    path: Path | None = None
    host: str = DEFAULT_SERVE_HOST
    port: int = DEFAULT_PORT
    url: str = DEFAULT_CONNECT_URL


def _spec_error(spec: str, why: str) -> RerunSpecError:
    forms = "\n  ".join(SPEC_FORMS)
    return RerunSpecError(f"--rerun {spec!r}: {why}. Allowed forms:\n  {forms}")


def _parse_port(spec: str, text: str) -> int:
    if not text.isdigit() or not 0 < int(text) < 65536:
        raise _spec_error(spec, f"port {text!r} is not a number in 1..65535")
    return int(text)


def parse_rerun_spec(spec: str, *, run_dir: str | Path | None = None) -> RerunSpec:
    """Parse ``save:PATH | serve[:HOST][:PORT] | connect[:URL] | off | default``.

    ``serve:9000`` and ``serve:0.0.0.0:9000`` and ``serve:0.0.0.0`` are all accepted; a bare
    ``serve`` binds 127.0.0.1:9876 (only this machine can connect). ``connect`` without a URL
    means the viewer on this machine. ``default`` writes ``RUN_DIR/recording.rrd`` when
    ``run_dir`` is given (else the Recorder's run directory decides). Raises ``RerunSpecError``
    naming the allowed forms.
    """
    text = spec.strip()
    head, sep, rest = text.partition(":")
    if text in ("off", "none"):
        return RerunSpec(mode="off")
    if text == "default":
        return RerunSpec(mode="save", path=None if run_dir is None else Path(run_dir) / "recording.rrd")
    if head == "save":
        if not rest:
            raise _spec_error(spec, "save needs a path, e.g. save:runs/field.rrd")
        return RerunSpec(mode="save", path=Path(rest).expanduser())
    if head == "serve":
        if not sep:
            return RerunSpec(mode="serve")
        if not rest:
            raise _spec_error(spec, "serve: needs a host and/or port after the colon")
        host, _, port_text = rest.rpartition(":")
        if not host and rest.isdigit():
            return RerunSpec(mode="serve", port=_parse_port(spec, rest))
        if not host:  # "serve:HOST"
            return RerunSpec(mode="serve", host=rest)
        return RerunSpec(mode="serve", host=host.strip("[]"), port=_parse_port(spec, port_text))
    if head == "connect":
        if not sep:
            return RerunSpec(mode="connect")
        if not rest.startswith(_URL_SCHEMES):
            raise _spec_error(spec, f"the viewer URL must start with one of {', '.join(_URL_SCHEMES)}")
        if urlsplit(rest).hostname is None:
            raise _spec_error(spec, f"the viewer URL {rest!r} has no host")
        return RerunSpec(mode="connect", url=rest)
    raise _spec_error(spec, "unknown form")


def url_host_port(url: str) -> tuple[str, int]:
    """The host and TCP port a ``connect`` URL names (80 / 443 by its scheme when it names none)."""
    parts = urlsplit(url)
    port = parts.port
    if port is None:
        port = 80 if parts.scheme == "rerun+http" else 443
    return parts.hostname or "127.0.0.1", port


def viewer_reachable(host: str, port: int, *, timeout_s: float = 0.3) -> bool:
    """True when something accepts a TCP connection on host:port (the viewer's gRPC port)."""
    try:
        with socket.create_connection((host, port), timeout=timeout_s):
            return True
    except OSError:
        return False
