"""Named configuration presets (hloc style) shared by every backend registry."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any


def resolve_preset(presets: Mapping[str, Mapping[str, Any]], name: str, overrides: Mapping[str, Any],
                   what: str) -> dict[str, Any]:
    """The preset ``name`` updated with ``overrides``; ``ValueError`` for an unknown name or option."""
    if name not in presets:
        raise ValueError(f"unknown {what} {name!r}; available: {sorted(presets)}")
    config = dict(presets[name])
    unknown = set(overrides) - set(config)
    if unknown:
        raise ValueError(f"unknown options for {what} {name!r}: {sorted(unknown)}; known: {sorted(config)}")
    config.update(overrides)
    return config
