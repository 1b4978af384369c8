"""The recorder's error (defined with the rest of the tree in :mod:`cfswarm.errors`) and the
hint every "truncated file" message ends with."""

from __future__ import annotations

from cfswarm.errors import RecordingError

__all__ = ["RecordingError", "recover_hint"]


def recover_hint(path: object) -> str:
    """The sentence every "truncated file" message ends with."""
    return f"run `cfswarm recover {path} OUT` to rewrite it with every complete message"
