"""Plug-in backends of the perception stages: one narrow interface per component, each backend with its
own parameters.

    @register("tracking", "lucas_kanade", params=LucasKanadeParams)
    def lucas_kanade(frames, uv0, occluded, params, object_radius_px, object_region_uv0=None): ...

A stage selects one by name (``tracking.backend=...``) and passes it ``backend_params`` (a dict, validated
against the backend's own dataclass, whose defaults the stage's key records). The classical backends
register when their modules are imported; a backend in another package registers through the entry-point
group ``egozero.backends`` (``name = "module:function"``), loaded the first time a backend is looked up.

Interfaces (see each kind's module):
- ``correspondence``: ``match(labels, image, params, exclude, further_view) -> {group: GroupMatch}``
  (``stages.matching``);
- ``tracking``: ``track(frames, uv0, occluded, params, object_radius_px, object_region_uv0=None) -> (uv (N, F, 2),
  visible (N, F))``
  (``stages.tracking``).
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from importlib.metadata import entry_points
from typing import Any, Callable

from pipeline.settings import apply_fields

KINDS = ("correspondence", "tracking")


@dataclass(frozen=True)
class Backend:
    kind: str
    name: str
    fn: Callable[..., Any]
    params_type: type

    def params(self, overrides: dict[str, Any] | None = None) -> Any:
        """The backend's params dataclass with ``overrides`` applied (type-checked)."""
        return apply_fields(self.params_type(), dict(overrides or {}), f"{self.kind} backend {self.name!r}")


_REGISTRY: dict[tuple[str, str], Backend] = {}
_plugins_loaded = False


def register(kind: str, name: str, *, params: type) -> Callable[[Callable[..., Any]], Callable[..., Any]]:
    """Register ``fn`` as the ``kind`` backend ``name`` (decorator); ``params``: its dataclass type."""
    if kind not in KINDS:
        raise ValueError(f"backend kind must be one of {KINDS}, got {kind!r}")
    if not dataclasses.is_dataclass(params):
        raise TypeError(f"{kind} backend {name!r}: params must be a dataclass type, got {params!r}")

    def wrap(fn: Callable[..., Any]) -> Callable[..., Any]:
        _REGISTRY[(kind, name)] = Backend(kind, name, fn, params)
        return fn

    return wrap


def _load_plugins() -> None:
    global _plugins_loaded
    if _plugins_loaded:
        return
    _plugins_loaded = True
    for ep in entry_points(group="egozero.backends"):
        ep.load()  # registering is the import's side effect


def get(kind: str, name: str) -> Backend:
    if (kind, name) not in _REGISTRY:
        _load_plugins()
    try:
        return _REGISTRY[(kind, name)]
    except KeyError:
        known = sorted(n for k, n in _REGISTRY if k == kind)
        raise ValueError(f"{kind}.backend must be one of {known}, got {name!r}") from None


def names(kind: str) -> list[str]:
    _load_plugins()
    return sorted(n for k, n in _REGISTRY if k == kind)
