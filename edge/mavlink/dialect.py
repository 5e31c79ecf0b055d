"""Generate the nutsedge MAVLink dialect with pymavlink's mavgen and import it.

The generated Python is never committed: at first use ``load_dialect`` copies ``nutsedge.xml``
and the standard XMLs it includes (common.xml -> standard.xml -> minimal.xml, taken from the
installed pymavlink) into a cache folder keyed by a hash of all those XMLs and the pymavlink
version, runs mavgen there (it resolves ``<include>`` relative to the including XML's folder)
and imports the module from that folder. A changed XML or another pymavlink gives another key,
so the dialect regenerates by itself.
"""

from __future__ import annotations

import contextlib
import hashlib
import importlib.metadata
import importlib.util
import io
import os
import re
import shutil
import sys
import tempfile
import threading
from pathlib import Path
from types import ModuleType

from edge.mavlink import _pymavlink  # noqa: F401  (sets MAVLINK20 before pymavlink loads)
from edge.mavlink.errors import DialectError

DIALECT_XML = Path(__file__).with_name("nutsedge.xml")
MODULE_NAME = "nutsedge"
SPRAY_TARGET_MSG_ID = 52100
"""NUTSEDGE_SPRAY_TARGET, in the free id range 52100-59999 (DESIGN.md)."""

_INCLUDE_RE = re.compile(r"<include>\s*([^<\s]+)\s*</include>")
_loaded: dict[Path, ModuleType] = {}
_lock = threading.Lock()


def default_cache_dir() -> Path:
    """``$XDG_CACHE_HOME/nutsedge/mavlink`` (``~/.cache/nutsedge/mavlink`` when unset)."""
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "nutsedge" / "mavlink"


def _standard_xml_dir() -> Path:
    import pymavlink

    return Path(pymavlink.__file__).resolve().parent / "dialects" / "v20"


def _include_closure(xml_path: Path, standard_dir: Path) -> list[Path]:
    """The standard XMLs ``xml_path`` includes, directly or not, in breadth-first order."""
    found: list[Path] = []
    queue = [xml_path]
    while queue:
        text = queue.pop(0).read_text(encoding="utf-8")
        for name in _INCLUDE_RE.findall(text):
            path = standard_dir / name
            if not path.is_file():
                raise DialectError(
                    f"dialect include {name!r} not found in pymavlink's {standard_dir}",
                    "install pymavlink>=2.4.40 (pip install '.[edge]') or fix the <include> in nutsedge.xml",
                )
            if path not in found:
                found.append(path)
                queue.append(path)
    return found


def dialect_key(xml_path: Path = DIALECT_XML) -> str:
    """Hash of the dialect XML, every XML it includes and the pymavlink version (16 hex digits)."""
    digest = hashlib.sha256()
    digest.update(importlib.metadata.version("pymavlink").encode())
    for path in [xml_path, *_include_closure(xml_path, _standard_xml_dir())]:
        digest.update(path.name.encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()[:16]


def _generate(xml_path: Path, out_dir: Path) -> None:
    from pymavlink.generator import mavgen, mavparse

    # mavgen validates against its XSD only when lxml is present (it warns and skips otherwise).
    validate = importlib.util.find_spec("lxml") is not None
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(prefix=".gen-", dir=out_dir.parent))
    try:
        shutil.copy2(xml_path, work / f"{MODULE_NAME}.xml")
        for include in _include_closure(xml_path, _standard_xml_dir()):
            shutil.copy2(include, work / include.name)
        opts = mavgen.Opts(
            str(work / f"{MODULE_NAME}.py"),
            wire_protocol=mavparse.PROTOCOL_2_0,
            language="Python3",
            validate=validate,
        )
        log = io.StringIO()
        try:
            # mavgen prints its progress and calls exit() on some errors.
            with contextlib.redirect_stdout(log), contextlib.redirect_stderr(log):
                ok = mavgen.mavgen(opts, [str(work / f"{MODULE_NAME}.xml")])
        except SystemExit:
            ok = False
        if not ok or not (work / f"{MODULE_NAME}.py").is_file():
            raise DialectError(
                f"mavgen failed on {xml_path}: {log.getvalue()[-2000:]}",
                "fix the dialect XML (it must validate against pymavlink's mavschema.xsd)",
            )
        try:
            work.rename(out_dir)
        except OSError:
            if not (out_dir / f"{MODULE_NAME}.py").is_file():  # another process did not win the race
                raise
    finally:
        shutil.rmtree(work, ignore_errors=True)


def load_dialect(*, xml_path: Path = DIALECT_XML, cache_dir: Path | None = None) -> ModuleType:
    """Return the generated dialect module, generating it into the cache first if needed.

    The module is loaded under a private name (not into ``pymavlink.dialects``), once per
    process and key. Raises ``DialectError`` when the XML does not generate.
    """
    key = dialect_key(xml_path)
    out_dir = (cache_dir or default_cache_dir()) / key
    with _lock:
        if out_dir in _loaded:
            return _loaded[out_dir]
        py_path = out_dir / f"{MODULE_NAME}.py"
        if not py_path.is_file():
            try:
                _generate(xml_path, out_dir)
            except OSError as err:
                raise DialectError(
                    f"cannot write the generated dialect under {out_dir.parent}: {err}",
                    "make the cache folder writable or set XDG_CACHE_HOME to a writable folder",
                ) from err
        name = f"_nutsedge_mavlink_{key}"
        spec = importlib.util.spec_from_file_location(name, py_path)
        if spec is None or spec.loader is None:
            raise DialectError(f"cannot import {py_path}", f"delete {out_dir} and run again")
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        try:
            spec.loader.exec_module(module)
        except Exception as err:  # generated code: whatever it raises means "regenerate it"
            del sys.modules[name]
            raise DialectError(
                f"generated dialect {py_path} does not import: {err}", f"delete {out_dir} and run again"
            ) from err
        if getattr(module, "WIRE_PROTOCOL_VERSION", None) != "2.0":
            raise DialectError(f"{py_path} is not MAVLink 2", f"delete {out_dir} and run again")
        _loaded[out_dir] = module
        return module


__all__ = ["DIALECT_XML", "SPRAY_TARGET_MSG_ID", "default_cache_dir", "dialect_key", "load_dialect"]
