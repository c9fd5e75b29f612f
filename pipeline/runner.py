"""Plan and run a DAG over a task's episodes.

Planning computes every key up front from code fingerprints, canonical parameters,
upstream keys and raw-recording digests, so a rerun with nothing changed touches no
data and starts no cluster. Per-episode stages are submitted as one task per
(stage, episode) whose upstream futures are its arguments: episodes flow through the
DAG independently, with a barrier only at fan-in stages (whose key is computed from the
episodes that actually reached them).
"""
from __future__ import annotations

import dataclasses
import importlib
import json
import time
import traceback
import uuid
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from tqdm import tqdm

from .cache import CacheStore, CorruptEntry
from .executors import LazyExecutor
from .versions import library_versions
from .hashing import canonical_json, file_digest, hash_parts
from .sources import DigestMemo, discover_folders, discover_memoised, sidecar_digests
from .stage import TASK_LEVEL, Dag, EpisodeSource, Inputs, Output, Stage, make_params


def load_dag(ref: str) -> Dag:
    """``module:attr`` where attr is a ``Dag`` or a function returning one."""
    mod, _, attr = ref.partition(":")
    obj = getattr(importlib.import_module(mod), attr or "build")
    dag = obj() if callable(obj) and not isinstance(obj, Dag) else obj
    if not isinstance(dag, Dag):
        raise TypeError(f"{ref} is not a Dag")
    return dag


@dataclass
class RunConfig:
    task: str
    dag_ref: str
    recordings: str
    cache_root: str
    dataset_dir: str  # datasets/<task>: holds dataset.zarr and runs/
    store_name: str = "dataset.zarr"  # the published store in dataset_dir (variants: another name)
    overrides: dict[str, dict[str, Any]] = field(default_factory=dict)
    force: tuple[str, ...] = ()
    only: str | None = None
    episodes: int | None = None
    scheduler: str = "local"
    workers: int | None = None
    dry_run: bool = False
    progress: bool = True


@dataclass
class StageInfo:
    stage: Stage
    params: Any
    fingerprint: str

    @property
    def params_canon(self) -> dict[str, Any]:
        return json.loads(canonical_json(self.params))


def episode_key(info: StageInfo, upstream_keys: dict[str, str], source: EpisodeSource | None) -> str:
    src = None
    if source is not None and not info.stage.upstream:
        src = {"digest": source.digest, "segment": source.segment}
    elif source is not None and info.stage.sidecars:  # the recording itself enters through the upstream keys
        src = {"sidecars": {n: source.sidecar_digest(n) for n in info.stage.sidecars}}
    return hash_parts("stage", info.stage.name, info.fingerprint, info.params, sorted(upstream_keys.items()), src)


def fan_in_key(info: StageInfo, live: dict[str, dict[str, str]]) -> str:
    return hash_parts("fan_in", info.stage.name, info.fingerprint, info.params,
                      sorted((e, sorted(k.items())) for e, k in live.items()))


def fan_in_episode_key(fkey: str, eid: str) -> str:
    return hash_parts("fan_in_episode", fkey, eid)


# ---------------------------------------------------------------- worker tasks
_DAGS: dict[str, Dag] = {}


def _dag(ref: str) -> Dag:
    if ref not in _DAGS:
        _DAGS[ref] = load_dag(ref)
    return _DAGS[ref]


def _check_output(out: Any, where: str) -> Output:
    if not isinstance(out, Output):
        raise TypeError(f"{where} returned {type(out).__name__}, expected pipeline.stage.Output")
    return out


def _failed_deps(deps: tuple[dict[str, Any], ...]) -> str | None:
    for d in deps:
        if d["status"] in ("failed", "skipped", "corrupt"):
            return f"upstream {d['stage']} {d['status']}"
        if d.get("drop"):
            return f"dropped at {d['stage']}: {d['drop']}"
    return None


def run_episode_task(cache_root: str, dag_ref: str, stage_name: str, eid: str, key: str, params: Any,
                     upstream: dict[str, str], source: EpisodeSource | None, force: bool, context: dict[str, Any],
                     *deps: dict[str, Any]) -> dict[str, Any]:
    """Compute one (stage, episode) unless cached. Never raises for a stage's own error."""
    res = {"stage": stage_name, "episode": eid, "key": key, "drop": None, "seconds": 0.0}
    why = _failed_deps(deps)
    if why:
        return {**res, "status": "skipped", "why": why}
    store = CacheStore(cache_root)
    if not force:
        commit = store.lookup(stage_name, key)
        if commit is not None:
            return {**res, "status": "cached", "drop": commit.get("drop")}
    t0 = time.perf_counter()
    current = None
    try:
        st = _dag(dag_ref)[stage_name]
        entries = {}
        for u, k in upstream.items():
            current = (u, k)
            entries[u] = store.open(u, k)
        current = None
        out = _check_output(st.fn(Inputs(eid, entries, source, context), params), f"stage {stage_name!r}")
        store.write(stage_name, key, out, {"episode": eid}, overwrite=force)
    except CorruptEntry as e:
        bad = next(((u, k) for u, k in upstream.items() if store.path(u, k) == e.path), current)
        if bad is not None:
            store.delete(*bad)
        return {**res, "status": "corrupt", "entry": list(bad) if bad else None, "error": str(e)}
    except Exception as e:  # noqa: BLE001 - recorded per episode; the batch goes on
        return {**res, "status": "failed", "error": f"{type(e).__name__}: {e}",
                "traceback": traceback.format_exc(limit=8), "seconds": time.perf_counter() - t0}
    return {**res, "status": "computed", "drop": out.drop, "seconds": time.perf_counter() - t0}


def run_fan_in_task(cache_root: str, dag_ref: str, stage_name: str, fkey: str, params: Any,
                    live: dict[str, dict[str, str]], force: bool, context: dict[str, Any]) -> list[dict[str, Any]]:
    store = CacheStore(cache_root)
    eids = sorted(live) + [TASK_LEVEL]
    keys = {e: fan_in_episode_key(fkey, e) for e in eids}
    base = {"stage": stage_name, "seconds": 0.0}
    commits = {e: store.lookup(stage_name, keys[e]) for e in eids}
    if not force and all(c is not None for c in commits.values()):
        return [{**base, "episode": e, "key": keys[e], "status": "cached", "drop": commits[e].get("drop")}
                for e in eids]
    t0 = time.perf_counter()
    try:
        st = _dag(dag_ref)[stage_name]
        inputs = {e: Inputs(e, {u: store.open(u, k) for u, k in ups.items()}, None, context) for e, ups in live.items()}
        outs = st.fn(inputs, params)
        if not isinstance(outs, dict) or set(outs) - set(eids):
            raise TypeError(f"fan-in stage {stage_name!r} must return a dict episode -> Output over its inputs")
        outs.setdefault(TASK_LEVEL, Output())
        missing = set(live) - set(outs)
        if missing:
            raise ValueError(f"fan-in stage {stage_name!r} returned no output for episodes {sorted(missing)}")
        results = []
        for e in eids:
            out = _check_output(outs[e], f"fan-in stage {stage_name!r}[{e}]")
            store.write(stage_name, keys[e], out, {"episode": e, "fan_in_key": fkey}, overwrite=force)
            results.append({**base, "episode": e, "key": keys[e], "status": "computed", "drop": out.drop})
    except CorruptEntry as e:
        for ups in live.values():
            for u, k in ups.items():
                if store.path(u, k) == e.path:
                    store.delete(u, k)
        return [{**base, "episode": TASK_LEVEL, "key": fkey, "status": "corrupt", "error": str(e)}]
    except Exception as e:  # noqa: BLE001
        err = f"{type(e).__name__}: {e}"
        return [{**base, "episode": TASK_LEVEL, "key": fkey, "status": "failed", "error": err,
                 "traceback": traceback.format_exc(limit=8)}]
    dt = time.perf_counter() - t0
    results[-1]["seconds"] = dt
    return results


# ---------------------------------------------------------------- the runner
class Runner:
    def __init__(self, cfg: RunConfig):
        self.cfg = cfg
        self.dag = load_dag(cfg.dag_ref)
        for name in cfg.force:
            self.dag[name]  # noqa: B018 - validates the name
        if cfg.only:
            self.dag[cfg.only]  # noqa: B018
        self.store = CacheStore(cfg.cache_root)
        # what every stage may read besides its inputs: the task and its folder (labels, specs); files a
        # stage's params name (``params.data_files(dataset_dir)``) enter its fingerprint by content
        self.context = {"task": cfg.task, "dataset_dir": str(Path(cfg.dataset_dir).resolve())}
        task_dir = Path(self.context["dataset_dir"])
        self.info = {}
        for s in self.dag.stages:
            params = make_params(s, cfg.overrides.get(s.name, {}))
            fp = s.fingerprint()
            if hasattr(params, "data_files"):  # by name within the task folder, never by absolute path
                files = [(str(f.relative_to(task_dir)) if f.is_relative_to(task_dir) else f.name, file_digest(f))
                         for f in params.data_files(task_dir)]
                fp = hash_parts("fingerprint", fp, files)
            self.info[s.name] = StageInfo(s, params, fp)
        self.selected = self.dag.upstream_closure(cfg.only) if cfg.only else set(self.dag.names)
        self.dataset_dir = Path(cfg.dataset_dir)
        self.previous = latest_manifest(self.dataset_dir)

    # -- sources
    def sources(self) -> list[EpisodeSource]:
        memo = DigestMemo(Path(self.cfg.cache_root) / "digests.json")
        disc = self.dag.discover or discover_folders
        root = next(st for st in self.dag.stages if not st.upstream)
        srcs = discover_memoised(disc, self.cfg.recordings, memo, self.info[root.name].params,
                                 Path(self.cfg.cache_root) / "discover.json")
        if any(st.sidecars for st in self.dag.stages):  # the digests of what sits beside each recording
            srcs = [dataclasses.replace(s, sidecars=sidecar_digests(Path(s.path), memo)) if Path(s.path).is_dir()
                    else s for s in srcs]
        memo.save()
        if self.cfg.episodes is not None:
            srcs = srcs[: self.cfg.episodes]
        if not srcs:
            raise FileNotFoundError(f"no recordings found in {self.cfg.recordings}")
        return srcs

    # -- why a (stage, episode) is to be computed, against the previous manifest
    def reason(self, name: str, eid: str, upstream: dict[str, str], source: EpisodeSource | None) -> str:
        prev = (self.previous or {}).get("stages", {}).get(name)
        if name in self.cfg.force:
            return "forced"
        if prev is None:
            return "stage never run"
        if eid not in prev.get("keys", {}):
            return "new episode"
        if eid in {f["episode"] for f in prev.get("failed", [])}:
            return "failed last run"
        info = self.info[name]
        if prev.get("fingerprint") != info.fingerprint:
            return "code changed"
        if prev.get("params") != info.params_canon:
            diff = [f"{k}: {prev['params'].get(k)!r} -> {v!r}" for k, v in info.params_canon.items()
                    if prev["params"].get(k) != v]
            return "params changed (" + ", ".join(diff) + ")"
        pu = prev.get("upstream", {}).get(eid, {})
        changed = [u for u, k in upstream.items() if pu.get(u) != k]
        if changed:
            return "upstream changed: " + ", ".join(changed)
        if source is not None and not self.dag[name].upstream and prev.get("digests", {}).get(eid) != source.digest:
            return "raw recording changed"
        if source is not None and self.dag[name].sidecars:
            now = {n: source.sidecar_digest(n) for n in self.dag[name].sidecars}
            was = prev.get("sidecar_digests", {}).get(eid, {})
            changed = [n for n in now if was.get(n) != now[n]]
            if changed:
                return "sidecar changed: " + ", ".join(changed)
        if prev["keys"][eid] == self.key_cache.get((name, eid)):
            return "entry missing from cache"
        return "inputs changed"

    def fan_in_reason(self, name: str) -> str:
        prev = (self.previous or {}).get("stages", {}).get(name)
        info = self.info[name]
        if name in self.cfg.force:
            return "forced"
        if prev is None:
            return "stage never run"
        if prev.get("fingerprint") != info.fingerprint:
            return "code changed"
        if prev.get("params") != info.params_canon:
            return "params changed"
        return "upstream changed (episodes or their keys)"

    def run(self) -> dict[str, Any]:
        t_start = time.perf_counter()
        started = datetime.now(timezone.utc)
        srcs = self.sources()
        by_id = {s.episode_id: s for s in srcs}
        eids = [s.episode_id for s in srcs]
        self.key_cache: dict[tuple[str, str], str] = {}
        self._computed: set[tuple[str, str]] = set()
        ex = LazyExecutor(self.cfg.scheduler, self.cfg.workers)
        bar = tqdm(total=0, desc=f"{self.cfg.task}", unit="task", disable=not self.cfg.progress or self.cfg.dry_run,
                   dynamic_ncols=True)
        try:
            # A corrupt entry found on read is deleted by the task that found it; the pass is then
            # repeated: it recomputes what is missing and reuses everything committed meanwhile.
            for _attempt in range(3):
                self._corrupt = False
                results: dict[str, dict[str, dict[str, Any]]] = {n: {} for n in self.dag.names}
                upstream_keys: dict[str, dict[str, dict[str, str]]] = {n: {} for n in self.dag.names}
                plan: dict[str, list[dict[str, Any]]] = {n: [] for n in self.dag.names}
                pending: list[str] = []  # per-episode stages waiting to be submitted (between fan-ins)
                phases = []  # where the wall time goes: one entry per batch of per-episode stages or fan-in
                for st in self.dag.stages:
                    if st.name not in self.selected:
                        continue
                    if st.fan_in:
                        phases.append(self._timed(self._flush, pending, eids, by_id, results, upstream_keys, plan,
                                                  ex, bar))
                        pending = []
                        phases.append(self._timed(self._fan_in, st, eids, results, upstream_keys, plan, ex, bar))
                    else:
                        pending.append(st.name)
                phases.append(self._timed(self._flush, pending, eids, by_id, results, upstream_keys, plan, ex, bar))
                if not self._corrupt:
                    break
        finally:
            bar.close()
            executor_name, executor_start_s = ex.name, ex.start_s
            ex.close()
        published = None
        failed = [r for n in self.dag.names for r in results[n].values() if r["status"] == "failed"]
        t_publish = time.perf_counter()
        if not self.cfg.dry_run and not self.cfg.only and self.dag.publish is not None:
            published = self._publish(eids, results)
        publish_s = time.perf_counter() - t_publish
        manifest = {
            "task": self.cfg.task,
            "started_utc": started.isoformat(),
            "wall_s": round(time.perf_counter() - t_start, 3),
            "executor": executor_name,
            "executor_start_s": round(executor_start_s, 3),
            "phases": [p for p in phases if p["stages"]],
            "publish_s": round(publish_s, 3),
            "dry_run": self.cfg.dry_run,
            "only": self.cfg.only,
            "force": list(self.cfg.force),
            "episodes": eids,
            "published": published,
            "stages": {},
            "failed": [{k: r.get(k) for k in ("stage", "episode", "error")} for r in failed],
            "versions": library_versions(),
        }
        for n in self.dag.names:
            if n not in self.selected:
                continue
            rs = results[n]
            by = lambda s: sorted(e for e, r in rs.items() if r["status"] == s and e != TASK_LEVEL)  # noqa: E731
            manifest["stages"][n] = {
                "fingerprint": self.info[n].fingerprint,
                "params": self.info[n].params_canon,
                "fan_in": self.dag[n].fan_in,
                "computed": by("computed"), "cached": by("cached"), "skipped": by("skipped"),
                "failed": [{"episode": e, "error": r.get("error"), "traceback": r.get("traceback")}
                           for e, r in sorted(rs.items()) if r["status"] == "failed"],
                "dropped": [{"episode": e, "reason": r["drop"]} for e, r in sorted(rs.items()) if r.get("drop")],
                "task_seconds": round(sum(r.get("seconds", 0.0) for r in rs.values()), 3),
                "keys": {e: r["key"] for e, r in sorted(rs.items()) if r.get("key")},
                "upstream": upstream_keys[n],
                "plan": plan[n],
            }
            if not self.dag[n].upstream:
                manifest["stages"][n]["digests"] = {e: by_id[e].digest for e in rs if e in by_id}
            if self.dag[n].sidecars:
                manifest["stages"][n]["sidecar_digests"] = {
                    e: {c: by_id[e].sidecar_digest(c) for c in self.dag[n].sidecars} for e in rs if e in by_id}
        if not self.cfg.dry_run:
            write_manifest(self.dataset_dir, manifest, started)
        return manifest

    def _timed(self, phase, first, *args) -> dict[str, Any]:
        """Run one phase (``_flush`` of the per-episode stages ``first``, or ``_fan_in`` of the stage ``first``)
        and say what it took: its stages, the wall seconds from its first submission to its last result (the
        executor's start included where it started there) and the tasks it computed."""
        names = [first.name] if isinstance(first, Stage) else list(first)
        before = len(self._computed)
        t0 = time.perf_counter()
        phase(first, *args)
        return {"stages": names, "wall_s": round(time.perf_counter() - t0, 3), "computed": len(self._computed) - before}

    # -- per-episode stages between two fan-ins
    def _flush(self, names, eids, by_id, results, upstream_keys, plan, ex, bar, alone: bool = False) -> None:
        """Submit the per-episode stages ``names`` for ``eids`` and collect them. An episode whose task was
        lost with its worker is run again by itself afterwards (``alone``): a worker killed for one task
        takes down the others queued on it, and those must not be reported for the one that did it."""
        futures = []
        meta: dict[int, tuple[str, str, str]] = {}  # id(future) -> (stage, episode, entry key)
        handles: dict[tuple[str, str], Any] = {}
        for name in names:
            st, info = self.dag[name], self.info[name]
            for eid in eids:
                prev = [results[u].get(eid) for u in st.upstream]
                if any(p is None for p in prev):
                    continue  # that episode failed before a fan-in, or a fan-in left it out
                ups = {u: p["key"] for u, p in zip(st.upstream, prev)}
                src = by_id[eid] if not st.upstream or st.sidecars or st.reads_recording else None
                key = episode_key(info, ups, src)
                self.key_cache[(name, eid)] = key
                upstream_keys[name][eid] = ups
                dep_handles = [handles.get((u, eid)) for u in st.upstream]
                force = name in self.cfg.force and (name, eid) not in self._computed
                commit = None if force else self.store.lookup(name, key)
                known_bad = _failed_deps(tuple(p for p in prev if p.get("status") != "pending"))
                if known_bad:
                    results[name][eid] = {"stage": name, "episode": eid, "key": key, "status": "skipped",
                                          "why": known_bad, "drop": None}
                    continue
                if commit is not None:
                    status = "computed" if (name, eid) in self._computed else "cached"
                    results[name][eid] = {"stage": name, "episode": eid, "key": key, "status": status,
                                          "drop": commit.get("drop")}
                    continue
                results[name][eid] = {"stage": name, "episode": eid, "key": key, "status": "pending", "drop": None}
                if self.cfg.dry_run:  # why it would be computed: only worth working out when asked
                    plan[name].append({"episode": eid, "key": key, "reason": self.reason(name, eid, ups, src)})
                    continue
                deps = [h for h in dep_handles if h is not None]
                fut = ex.submit(run_episode_task, self.cfg.cache_root, self.cfg.dag_ref, name, eid, key,
                                info.params, ups, src, force, self.context, *deps, key=f"{name}|{eid}|{key[:10]}|{uuid.uuid4().hex[:8]}")
                handles[(name, eid)] = fut
                meta[id(fut)] = (name, eid, key)
                futures.append(fut)
        if not futures:
            return
        bar.total += len(futures)
        bar.refresh()
        corrupt = False
        killed = False
        lost: list[tuple[str, str]] = []
        for fut in ex.as_completed(futures):
            try:
                r = fut.result()
            except Exception as e:  # noqa: BLE001 - the task never returned (its worker died each time it ran
                # it: killed for memory, a crash in native code), or an upstream task of it did
                name, eid, key = meta[id(fut)]
                r = {"stage": name, "episode": eid, "key": key, "status": "failed", "drop": None,
                     "error": lost_task_error(e, alone)}
                lost.append((name, eid))
                killed |= _is_killed_worker(e)
            results[r["stage"]][r["episode"]] = r
            if r["status"] == "computed":
                self._computed.add((r["stage"], r["episode"]))
            corrupt |= r["status"] == "corrupt"
            bar.update(1)
            bar.set_postfix_str(f"{r['stage']}:{r['episode']} {r['status']}", refresh=False)
        self._corrupt |= corrupt
        order = {n: i for i, n in enumerate(self.dag.names)}
        for name, eid in sorted(lost, key=lambda ne: order[ne[0]]):  # a lost task's dependents raised its
            # error too: they were never run
            failed_up = [u for u in self.dag[name].upstream
                         if results[u].get(eid, {}).get("status") in ("failed", "skipped")]
            if failed_up:
                r = results[name][eid]
                results[name][eid] = {**{k: v for k, v in r.items() if k != "error"}, "status": "skipped",
                                      "why": f"upstream failed: {', '.join(failed_up)}"}
        if killed and not alone:
            for eid in sorted({e for _, e in lost}):  # one episode at a time: nothing else shares its worker
                for name in names:
                    results[name].pop(eid, None)
                self._flush(names, [eid], by_id, results, upstream_keys, plan, ex, bar, alone=True)

    def _fan_in(self, st: Stage, eids, results, upstream_keys, plan, ex, bar) -> None:
        info = self.info[st.name]
        live = {}
        for eid in eids:
            prev = [results[u].get(eid) for u in st.upstream]
            if all(p is not None and p["status"] in ("computed", "cached", "pending") and not p.get("drop")
                   for p in prev):
                live[eid] = {u: p["key"] for u, p in zip(st.upstream, prev)}
        upstream_keys[st.name] = live
        if not live:
            return
        fkey = fan_in_key(info, live)
        force = st.name in self.cfg.force and (st.name, TASK_LEVEL) not in self._computed
        keys = {e: fan_in_episode_key(fkey, e) for e in list(live) + [TASK_LEVEL]}
        commits = {e: None if force else self.store.lookup(st.name, k) for e, k in keys.items()}
        if all(c is not None for c in commits.values()):
            rs = [{"stage": st.name, "episode": e, "key": keys[e], "status": "cached", "drop": commits[e].get("drop")}
                  for e in keys]
        elif self.cfg.dry_run:
            plan[st.name].append({"episode": "*", "key": fkey, "reason": self.fan_in_reason(st.name)})
            rs = [{"stage": st.name, "episode": e, "key": keys[e], "status": "pending", "drop": None} for e in live]
        else:
            bar.total += 1
            try:
                rs = ex.submit(run_fan_in_task, self.cfg.cache_root, self.cfg.dag_ref, st.name, fkey, info.params,
                               live, force, self.context, key=f"{st.name}|fan_in|{fkey[:10]}").result()
            except Exception as e:  # noqa: BLE001 - its worker died each time (see lost_task_error)
                rs = [{"stage": st.name, "episode": TASK_LEVEL, "key": keys[TASK_LEVEL], "status": "failed",
                       "drop": None, "error": lost_task_error(e)}]
            bar.update(1)
        for r in rs:
            if r["status"] == "computed":
                self._computed.add((st.name, r["episode"]))
            self._corrupt |= r["status"] == "corrupt"
            if r["episode"] == TASK_LEVEL and r["status"] in ("failed", "corrupt"):
                for e in live:  # a fan-in failure fails every episode at it
                    results[st.name][e] = {**r, "episode": e}
            results[st.name][r["episode"]] = r

    def _publish(self, eids, results) -> dict[str, Any] | None:
        last = self.dag.stages[-1].name
        finals = {e: results[last][e] for e in eids
                  if e in results[last] and results[last][e]["status"] in ("computed", "cached")
                  and not results[last][e].get("drop")}
        provenance = {n: {"fingerprint": self.info[n].fingerprint, "params": self.info[n].params_canon}
                      for n in self.dag.names}
        # how the store is made (code, parameters, inputs): it decides whether the store is rewritten; its
        # content_key (pipeline.store.content_key) is a digest of what it holds, which trainings key on
        build_key = hash_parts("publish", provenance, sorted((e, r["key"]) for e, r in finals.items()))
        store_path = self.dataset_dir / self.cfg.store_name
        if not finals:  # every episode failed or was dropped: keep whatever store there is
            return {"path": str(store_path), "content_key": None, "episodes": 0, "written": False,
                    "reason": "no episode reached the last stage: the store was not written"}
        old = _store_keys(store_path)
        if old["build_key"] == build_key:
            return {"path": str(store_path), "content_key": old["content_key"], "episodes": len(finals),
                    "written": False}
        entries = {e: {n: self.store.open(n, results[n][e]["key"]) for n in self.dag.names
                       if e in results[n] and results[n][e].get("key")} for e in finals}
        task_level = {n: self.store.open(n, results[n][TASK_LEVEL]["key"]) for n in self.dag.names
                      if TASK_LEVEL in results[n] and results[n][TASK_LEVEL]["status"] in ("computed", "cached")}
        dropped = {e: {"stage": n, "reason": results[n][e]["drop"]} for n in self.dag.names
                   for e in eids if results[n].get(e, {}).get("drop")}
        attrs = {"task": self.cfg.task, "build_key": build_key, "provenance": provenance,
                 "episode_keys": {e: {n: ent.key for n, ent in es.items()} for e, es in entries.items()},
                 "dropped": dropped, "versions": library_versions()}
        self.dag.publish(store_path, entries, task_level, attrs)
        content_key = _store_keys(store_path)["content_key"]
        return {"path": str(store_path), "content_key": content_key, "episodes": len(finals), "written": True,
                "content_changed": content_key != old["content_key"]}


def _store_keys(path: Path) -> dict[str, str | None]:
    import zarr

    try:
        attrs = zarr.open_group(str(path), mode="r").attrs
        return {"build_key": attrs.get("build_key"), "content_key": attrs.get("content_key")}
    except Exception:  # noqa: BLE001 - no store yet, or an unreadable one: rewrite it
        return {"build_key": None, "content_key": None}


def _is_killed_worker(e: BaseException) -> bool:
    from distributed import KilledWorker

    return isinstance(e, KilledWorker)


def lost_task_error(e: BaseException, alone: bool = False) -> str:
    """The error of a task that never returned a result (``alone``: it was the only task on the cluster)."""
    if _is_killed_worker(e):
        where = " while it ran alone" if alone else ""
        return (f"worker lost: every worker that ran it died{where} ({e}); a worker is killed when it passes its "
                "memory limit (--worker-memory), or by a crash in native code")
    return f"{type(e).__name__}: {e}"


def write_manifest(dataset_dir: Path, manifest: dict[str, Any], started: datetime) -> Path:
    runs = dataset_dir / "runs"
    runs.mkdir(parents=True, exist_ok=True)
    stamp = started.strftime("%Y%m%dT%H%M%S.%fZ")
    path = runs / f"{stamp}.json"
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(manifest, indent=1, sort_keys=True))
    tmp.replace(path)
    return path


def manifests(dataset_dir: Path) -> list[Path]:
    return sorted((dataset_dir / "runs").glob("*.json"))


def latest_manifest(dataset_dir: Path) -> dict[str, Any] | None:
    """The newest manifest of a full (not --only) run; else the newest of any. Read newest first, up to the
    first full run (a task's history grows by one manifest a run: reading them all made a no-op slower)."""
    newest = None
    for p in reversed(manifests(dataset_dir)):
        try:
            doc = json.loads(p.read_text())
        except (json.JSONDecodeError, OSError):
            continue
        if not doc.get("only"):
            return doc
        newest = newest or doc
    return newest
