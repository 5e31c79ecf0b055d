"""The Rerun SDK internals the recorder relies on, in one place (rerun-sdk 0.41, pinned).

``Recorder`` rotates its ``.rrd`` files without the SDK's public ``RecordingStream.save(path,
default_blueprint=...)``, which makes a new blueprint stream for every file that the SDK never
frees (2 threads and ~3 MB a file, rerun-io/rerun#2116). Doing so takes private API:

- ``rerun_bindings.new_blueprint`` and ``RecordingStream._from_native``: one blueprint stream,
  made once;
- ``Blueprint._log_to_stream``: the layout logged again into that stream's fresh memory sink;
- ``rerun_bindings.save(path, default_blueprint=storage, recording=native)``: the file sink of
  the SDK's own ``rerun.sinks.save``, given that storage instead of a new stream.

:func:`missing_internals` says which of them this SDK lacks or has changed;
tests/edge/test_rerun_compat.py fails loudly on an SDK where it is not empty. Every caller falls
back to the public path (and its leak) when a call here raises.
"""

from __future__ import annotations

import inspect
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    import rerun as rr
    import rerun.blueprint as rrb

TESTED_SDK = "0.41.0"
"""The rerun-sdk these internals were read from (pyproject.toml pins it)."""

_SAVE_PARAMS = ("path", "default_blueprint", "recording")
_NEW_BLUEPRINT_PARAMS = ("application_id", "make_default", "make_thread_default", "default_enabled")


def _params(fn: Any) -> tuple[str, ...]:
    try:
        return tuple(inspect.signature(fn).parameters)
    except (TypeError, ValueError):  # a builtin without a text signature
        return ()


def missing_internals() -> list[str]:
    """What of the private API above this SDK lacks or has changed ([] when all is there)."""
    import rerun as rr
    import rerun.blueprint as rrb
    import rerun_bindings

    problems = []
    if rr.__version__ != TESTED_SDK:
        problems.append(f"rerun-sdk {rr.__version__}, these internals were read from {TESTED_SDK}")
    for name, expected in (("save", _SAVE_PARAMS), ("new_blueprint", _NEW_BLUEPRINT_PARAMS)):
        fn = getattr(rerun_bindings, name, None)
        if fn is None:
            problems.append(f"rerun_bindings.{name} is gone")
        elif _params(fn)[: len(expected)] != expected:
            problems.append(f"rerun_bindings.{name}{_params(fn)} no longer takes {expected}")
    if not callable(getattr(rrb.Blueprint, "_log_to_stream", None)):
        problems.append("rerun.blueprint.Blueprint._log_to_stream is gone")
    elif _params(rrb.Blueprint._log_to_stream) != ("self", "stream"):
        problems.append(f"Blueprint._log_to_stream{_params(rrb.Blueprint._log_to_stream)} changed")
    for name in ("_from_native", "to_native", "memory_recording"):
        if not callable(getattr(rr.RecordingStream, name, None)):
            problems.append(f"rerun.RecordingStream.{name} is gone")
    return problems


def new_blueprint_stream(application_id: str) -> rr.RecordingStream:
    """A blueprint stream that is nobody's default (private: ``rerun_bindings.new_blueprint``)."""
    import rerun as rr
    import rerun_bindings

    native = rerun_bindings.new_blueprint(
        application_id=application_id, make_default=False, make_thread_default=False, default_enabled=True
    )
    return rr.RecordingStream._from_native(native)


def blueprint_storage(stream: rr.RecordingStream, blueprint: rrb.BlueprintLike, *, sequence: int) -> Any:
    """Log ``blueprint`` into a fresh memory sink of ``stream`` (at blueprint time ``sequence``)
    and return that sink's storage (private: ``Blueprint._log_to_stream``)."""
    memory = stream.memory_recording()  # a fresh sink: this file's copy only
    stream.set_time("blueprint", sequence=sequence)
    blueprint.to_blueprint()._log_to_stream(stream)
    return memory.storage


def save_with_blueprint(rec: rr.RecordingStream, path: Path, storage: Any) -> None:
    """Send ``rec`` to a new file sink at ``path`` whose file opens with the blueprint in
    ``storage`` (private: ``rerun_bindings.save``, as ``rerun.sinks.save`` calls it)."""
    import rerun_bindings

    rerun_bindings.save(path=str(path), default_blueprint=storage, recording=rec.to_native())
