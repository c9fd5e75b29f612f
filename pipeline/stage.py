"""Stage and DAG declarations.

A stage is a pure function from one episode's upstream outputs (or, for a fan-in
stage, from all episodes' upstream outputs) to named arrays and JSON attributes.

    @stage("triangulate", upstream=("ingest", "tracking"), params=TriangulateParams)
    def triangulate(inputs: Inputs, params: TriangulateParams) -> Output: ...

    @stage("outliers", upstream=("episode",), params=MadParams, fan_in=True)
    def outliers(inputs: dict[str, Inputs], params: MadParams) -> dict[str, Output]: ...
"""
from __future__ import annotations

import dataclasses
import json
import typing
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping

import numpy as np

from .hashing import code_fingerprint

TASK_LEVEL = "__task__"  # key of a fan-in stage's task-level output


@dataclass
class Output:
    """What a stage returns for one episode.

    ``drop``: a reason string to exclude the episode from everything downstream (the
    decision itself is cached, like any output)."""

    arrays: dict[str, np.ndarray] = field(default_factory=dict)
    attrs: dict[str, Any] = field(default_factory=dict)
    drop: str | None = None


@dataclass(frozen=True)
class EpisodeSource:
    """The raw input of one episode: a recording folder, optionally one segment of it.

    ``digest``: content digest of the recording's files (the first stage's key input).
    """

    episode_id: str
    path: str
    digest: str
    segment: dict[str, Any] | None = None


class Inputs(Mapping[str, Any]):
    """One episode's inputs: upstream stage name -> cache ``Entry``; ``.source`` for the first stage."""

    def __init__(self, episode_id: str, entries: dict[str, Any], source: EpisodeSource | None,
                 context: dict[str, Any] | None = None):
        self.episode_id = episode_id
        self._entries = entries
        self.source = source
        self.context = context or {}  # {"task", "dataset_dir"}

    def __getitem__(self, k: str) -> Any:
        try:
            return self._entries[k]
        except KeyError:
            raise KeyError(f"stage input {k!r} not declared upstream (have {sorted(self._entries)})") from None

    def __iter__(self):
        return iter(self._entries)

    def __len__(self) -> int:
        return len(self._entries)


@dataclass(frozen=True)
class Stage:
    name: str
    fn: Callable[..., Any]
    params_type: type
    upstream: tuple[str, ...] = ()
    fan_in: bool = False

    @property
    def module(self) -> str:
        return self.fn.__module__

    def fingerprint(self) -> str:
        return code_fingerprint(self.module)


def stage(name: str, *, upstream: tuple[str, ...] = (), params: type | None = None, fan_in: bool = False):
    """Declare a stage (decorator). ``params``: a dataclass type whose defaults are the paper's values."""

    def wrap(fn: Callable[..., Any]) -> Stage:
        ptype = params if params is not None else NoParams
        if not dataclasses.is_dataclass(ptype):
            raise TypeError(f"stage {name!r}: params must be a dataclass type, got {ptype!r}")
        return Stage(name=name, fn=fn, params_type=ptype, upstream=tuple(upstream), fan_in=fan_in)

    return wrap


@dataclass(frozen=True)
class NoParams:
    pass


@dataclass
class Dag:
    """Stages in topological order; ``publish`` writes the final store from the last stage's entries."""

    stages: list[Stage]
    publish: Callable[..., None] | None = None
    discover: Callable[[str], list[EpisodeSource]] | None = None

    def __post_init__(self) -> None:
        seen: set[str] = set()
        for s in self.stages:
            if s.name in seen:
                raise ValueError(f"duplicate stage name {s.name!r}")
            for u in s.upstream:
                if u not in seen:
                    raise ValueError(f"stage {s.name!r}: upstream {u!r} is not declared before it")
            seen.add(s.name)
        roots = [s.name for s in self.stages if not s.upstream]
        if len(roots) != 1:
            raise ValueError(f"a DAG needs exactly one source stage, got {roots}")

    @property
    def names(self) -> list[str]:
        return [s.name for s in self.stages]

    def __getitem__(self, name: str) -> Stage:
        for s in self.stages:
            if s.name == name:
                return s
        raise KeyError(f"no stage {name!r}; stages are {self.names}")

    def downstream(self, name: str) -> set[str]:
        """``name`` and every stage that depends on it, directly or not."""
        out = {name}
        for s in self.stages:
            if any(u in out for u in s.upstream):
                out.add(s.name)
        return out

    def upstream_closure(self, name: str) -> set[str]:
        out = {name}
        for s in reversed(self.stages):
            if s.name in out:
                out.update(s.upstream)
        return out


def _coerce(value: Any, typ: Any, where: str) -> Any:
    origin = typing.get_origin(typ)
    if typ is bool or typ == "bool":
        if isinstance(value, bool):
            return value
        if isinstance(value, str) and value.lower() in ("true", "false", "1", "0"):
            return value.lower() in ("true", "1")
        raise ValueError(f"{where}: expected a bool, got {value!r}")
    if typ in (int, "int"):
        if isinstance(value, bool) or not float(value).is_integer():
            raise ValueError(f"{where}: expected an int, got {value!r}")
        return int(value)
    if typ in (float, "float"):
        return float(value)
    if typ in (str, "str"):
        return str(value)
    if origin in (tuple, list):
        return tuple(value) if origin is tuple else list(value)
    return value


def parse_value(text: str) -> Any:
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def make_params(st: Stage, overrides: Mapping[str, Any]) -> Any:
    """The stage's params dataclass with ``overrides`` (field -> value) applied and type-checked."""
    fields = {f.name: f for f in dataclasses.fields(st.params_type)}
    hints = typing.get_type_hints(st.params_type)
    kwargs = {}
    for k, v in overrides.items():
        if k not in fields:
            raise ValueError(f"stage {st.name!r} has no parameter {k!r}; it has {sorted(fields)}")
        kwargs[k] = _coerce(v, hints.get(k, fields[k].type), f"{st.name}.{k}")
    return st.params_type(**kwargs)


def split_overrides(sets: list[str], dag_names: list[str], extra_scopes: tuple[str, ...] = ()) -> dict[str, dict[str, Any]]:
    """Parse ``stage.param=value`` strings into {stage: {param: value}}."""
    out: dict[str, dict[str, Any]] = {}
    for s in sets:
        if "=" not in s or "." not in s.split("=", 1)[0]:
            raise ValueError(f"--set expects stage.param=value, got {s!r}")
        lhs, rhs = s.split("=", 1)
        scope, param = lhs.split(".", 1)
        if scope not in dag_names and scope not in extra_scopes:
            raise ValueError(f"--set {s!r}: no stage {scope!r}; stages are {dag_names}")
        out.setdefault(scope, {})[param] = parse_value(rhs)
    return out
