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
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping

import numpy as np

from .hashing import code_fingerprint
from .settings import apply_fields, split_sets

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

    ``digest``: content digest of the recording's files (the first stage's key input), ``sidecars/`` left
    out: a stage that reads ``sidecars/<name>/`` declares it (``stage(..., sidecars=(name,))``) and its key
    takes that sidecar's digest.
    """

    episode_id: str
    path: str
    digest: str
    segment: dict[str, Any] | None = None
    sidecars: tuple[tuple[str, str], ...] = ()  # (name, digest) of the recording's sidecars/<name>/

    def sidecar_digest(self, name: str) -> str | None:
        return dict(self.sidecars).get(name)


class Inputs(Mapping[str, Any]):
    """One episode's inputs: upstream stage name -> cache ``Entry``; ``.source`` for the first stage and the
    stages that read the recording or its sidecars."""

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
    sidecars: tuple[str, ...] = ()
    reads_recording: bool = False  # it reads the recording itself (its frames): it is given ``inputs.source``

    @property
    def module(self) -> str:
        return self.fn.__module__

    def fingerprint(self) -> str:
        return code_fingerprint(self.module)


def stage(name: str, *, upstream: tuple[str, ...] = (), params: type | None = None, fan_in: bool = False,
          sidecars: tuple[str, ...] = (), reads_recording: bool = False):
    """Declare a stage (decorator). ``params``: a dataclass type whose defaults are the paper's values;
    ``sidecars``: the recording sidecars (``<recording>/sidecars/<name>/``) it reads, whose digests enter
    its key (a per-episode stage only); ``reads_recording``: it reads the recording's files (the RGB frames,
    which no cache entry copies) through ``inputs.source``; the recording's digest reaches its key through
    the first stage's key, upstream of it."""

    def wrap(fn: Callable[..., Any]) -> Stage:
        ptype = params if params is not None else NoParams
        if not dataclasses.is_dataclass(ptype):
            raise TypeError(f"stage {name!r}: params must be a dataclass type, got {ptype!r}")
        if (sidecars or reads_recording) and fan_in:
            raise TypeError(f"stage {name!r}: a fan-in stage cannot read sidecars or recordings")
        return Stage(name=name, fn=fn, params_type=ptype, upstream=tuple(upstream), fan_in=fan_in,
                     sidecars=tuple(sidecars), reads_recording=reads_recording)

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
    report: Callable[[Any], Any] | None = None  # store path -> the folder of its human-readable report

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


def make_params(st: Stage, overrides: Mapping[str, Any]) -> Any:
    """The stage's params dataclass with ``overrides`` (field -> value) applied and type-checked."""
    return apply_fields(st.params_type(), dict(overrides), f"stage {st.name!r}")


def split_overrides(sets: list[str], dag_names: list[str], extra_scopes: tuple[str, ...] = ()) -> dict[str, dict[str, Any]]:
    """Parse ``stage.param=value`` strings into {stage: {param: value}}."""
    try:
        return split_sets(sets, list(dag_names) + list(extra_scopes))
    except ValueError as e:
        raise ValueError(f"{e} (stages are {dag_names})") from None
