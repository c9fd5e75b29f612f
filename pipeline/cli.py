"""``egozero``: the command line.

    egozero dataset --task T [--episodes N] [--recordings DIR] [--set stage.param=value ...]
                    [--force STAGE] [--only STAGE] [--scheduler local|sync|tcp://H:P] [--workers N] [--dry-run]
    egozero status  --task T
    egozero cache gc [--dry-run]
    egozero record | train | eval | table ...   (registered by their packages: pipeline.commands)
"""
from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path
from typing import Any

from .stage import split_overrides
from .tasks import Layout, load_task


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--task", required=True)
    p.add_argument("--root", default=None, help="project root (default: . or $EGOZERO_ROOT)")
    p.add_argument("--recordings", default=None, help="recordings folder (default: recordings/<task>)")
    p.add_argument("--episodes", type=int, default=None, help="use the first N recordings")
    p.add_argument("--set", dest="sets", action="append", default=[], metavar="STAGE.PARAM=VALUE")
    p.add_argument("--dag", default=None, help="module:function building the DAG (default: from the task spec)")
    p.add_argument("--store", default="dataset.zarr", help="the store's name in datasets/<task>/ (variants)")


def _config(args: argparse.Namespace, dry_run: bool):
    from .runner import RunConfig, load_dag

    layout = Layout.from_env(args.root)
    spec = load_task(layout, args.task)
    dag_ref = args.dag or spec.dag
    dag = load_dag(dag_ref)
    overrides = split_overrides(spec.param_sets() + list(args.sets), dag.names)
    return layout, spec, RunConfig(
        task=args.task, dag_ref=dag_ref,
        recordings=str(Path(args.recordings).resolve()) if args.recordings else str(layout.recordings(args.task)),
        cache_root=str(layout.cache), dataset_dir=str(layout.dataset_dir(args.task)), overrides=overrides,
        force=tuple(getattr(args, "force", []) or ()), only=getattr(args, "only", None), episodes=args.episodes,
        scheduler=getattr(args, "scheduler", "sync"), workers=getattr(args, "workers", None), dry_run=dry_run,
        progress=not getattr(args, "quiet", False), store_name=args.store,
    )


def _table(rows: list[list[Any]], head: list[str]) -> str:
    cols = [head] + [[str(c) for c in r] for r in rows]
    w = [max(len(r[i]) for r in cols) for i in range(len(head))]
    line = lambda r: "  ".join(c.ljust(w[i]) if i == 0 else c.rjust(w[i]) for i, c in enumerate(r))  # noqa: E731
    return "\n".join([line(head), "  ".join("-" * x for x in w)] + [line(r) for r in cols[1:]])


def _where(manifest: dict[str, Any]) -> str:
    """Where the wall time went: each phase that computed (its stages; the first includes the executor's start)
    and the publish step."""
    parts = []
    for ph in manifest.get("phases", []):
        if ph["computed"]:
            names = ph["stages"]
            label = names[0] if len(names) == 1 else f"{names[0]}..{names[-1]}"
            parts.append(f"{ph['wall_s']:.1f} s {label}")
    if manifest.get("publish_s"):
        parts.append(f"{manifest['publish_s']:.1f} s publish")
    return f" ({', '.join(parts)})" if parts else ""


def summary(manifest: dict[str, Any]) -> str:
    rows = []
    for n, s in manifest["stages"].items():
        rows.append([n, len(s["computed"]), len(s["cached"]), len(s["dropped"]), len(s["failed"]),
                     len(s["skipped"]), f"{s['task_seconds']:.1f}"])
    out = [_table(rows, ["stage", "computed", "cached", "dropped", "failed", "skipped", "task s"])]
    out.append(f"wall {manifest['wall_s']:.1f} s on {manifest['executor']}" + _where(manifest))
    if manifest.get("published"):
        p = manifest["published"]
        state = p.get("reason") or ("written" if p["written"] else "unchanged")
        out.append(f"store {p['path']}: {p['episodes']} episodes ({state})")
    for f in manifest["failed"]:
        out.append(f"FAILED {f['stage']} / {f['episode']}: {f['error']}")
    return "\n".join(out)


def cmd_dataset(args: argparse.Namespace) -> int:
    if not args.worker_memory:
        return _cmd_dataset(args)
    from .executors import MEMORY_ENV

    before = os.environ.get(MEMORY_ENV)
    os.environ[MEMORY_ENV] = args.worker_memory  # read where the LocalCluster starts; for this run only
    try:
        return _cmd_dataset(args)
    finally:
        if before is None:
            os.environ.pop(MEMORY_ENV, None)
        else:
            os.environ[MEMORY_ENV] = before


def _cmd_dataset(args: argparse.Namespace) -> int:
    from . import uptodate
    from .hashing import load_fingerprints, save_fingerprints

    layout = Layout.from_env(args.root)
    spec = load_task(layout, args.task)
    task_dir = layout.dataset_dir(args.task)
    memo = layout.cache / "fingerprints.json"  # code fingerprints, valid while the files' texts are unchanged
    load_fingerprints(memo)  # before the first fingerprint: the up-to-date check's, the recorder's, the stages'
    record = args.record and spec.simulated and not args.recordings and not args.dry_run
    checked = not (args.dry_run or args.force or args.only or args.full)

    def sig() -> str | None:
        rec_dir = Path(args.recordings) if args.recordings else layout.recordings(args.task)
        try:
            return uptodate.signature(task_dir, args.dag or spec.dag, rec_dir, spec.param_sets() + list(args.sets),
                                      args.episodes, args.store, record, args.task)
        except (ImportError, OSError):  # the full run below says what is missing
            return None

    s0 = sig() if checked else None
    if s0 is not None:
        hit = uptodate.check(task_dir, s0)
        if hit is not None:
            _save_memo(save_fingerprints, memo)
            print(f"up to date: nothing the run reads has changed since the run of {hit['run_started_utc']} "
                  f"(`--full` plans every key again); store: {hit['store']}")
            report = Path(hit["report"]) if hit.get("report") else None
            if report is not None and report.exists():
                print()
                print(report.read_text().rstrip())
            return 0
    from .runner import Runner

    _, _, cfg = _config(args, dry_run=args.dry_run)
    if record:
        from .commands import recorder

        recorder("simulated")(layout, args.task, args.episodes, scheduler=args.scheduler, workers=args.workers)
    signature = None if args.dry_run or args.only else sig()  # what this run reads (after any recording)
    m = Runner(cfg).run()
    _save_memo(save_fingerprints, memo)
    if args.dry_run:
        for n, s in m["stages"].items():
            plan = s["plan"]
            print(f"{n}: {len(plan)} to compute, {len(s['cached'])} cached")
            reasons: dict[str, list[str]] = {}
            for p in plan:
                reasons.setdefault(p["reason"], []).append(p["episode"])
            for r, es in reasons.items():
                print(f"    {len(es):4d} x {r}  ({', '.join(es[:4])}{' ...' if len(es) > 4 else ''})")
        return 0
    print(summary(m))
    from .runner import load_dag

    dag = load_dag(cfg.dag_ref)
    report = dag.report(Path(cfg.dataset_dir) / cfg.store_name) / "summary.md" if dag.report else None
    if m.get("published") and m["published"]["episodes"] and report is not None and report.exists():
        print()
        print(report.read_text().rstrip())
        print(f"\nreport: {report.parent} (summary.md, figures); store: {m['published']['path']}")
    if m["failed"] or not m.get("published"):
        uptodate.forget(task_dir)
    elif signature is not None:
        uptodate.save(task_dir, signature, Path(m["published"]["path"]), report, m.get("started_utc", ""))
    if m["failed"]:
        print(f"{len(m['failed'])} (stage, episode) failed; details in {cfg.dataset_dir}/runs/", file=sys.stderr)
        return 1
    return 0


def _save_memo(save, memo: Path) -> None:
    try:
        save(memo)
    except OSError:
        pass  # a memo only: the next run walks the imports again


def cmd_status(args: argparse.Namespace) -> int:
    from .runner import Runner, latest_manifest

    layout, spec, cfg = _config(args, dry_run=True)
    cfg.progress = False
    prev = latest_manifest(Path(cfg.dataset_dir)) or {"stages": {}}
    m = Runner(cfg).run()
    rows = []
    for n, s in m["stages"].items():
        stale = sum(1 for p in s["plan"] if p["reason"] not in ("new episode", "stage never run"))
        failed = len(prev["stages"].get(n, {}).get("failed", []))
        rows.append([n, len(s["cached"]), len(s["plan"]), stale, failed])
    print(_table(rows, ["stage", "cached", "to compute", "of which stale", "failed last run"]))
    store = Path(cfg.dataset_dir) / cfg.store_name
    print(f"store: {store} {'present' if store.exists() else 'absent'}")
    return 0


def cmd_cache_gc(args: argparse.Namespace) -> int:
    from .cache import CacheStore
    from .runner import manifests

    layout = Layout.from_env(args.root)
    keep: set[tuple[str, str]] = set()
    for d in sorted((layout.root / "datasets").glob("*/runs")):
        for p in manifests(d.parent)[-args.keep_runs:]:
            m = json.loads(p.read_text())
            for n, s in m["stages"].items():
                keep.update((n, k) for k in s["keys"].values())
    res = CacheStore(layout.cache).gc(keep, dry_run=args.dry_run)
    print(f"{'would remove' if args.dry_run else 'removed'} {res['removed']} entries "
          f"({res['bytes_freed'] / 1e6:.1f} MB), kept {res['kept']}, temporary folders removed {res['tmp_removed']}")
    return 0


ENGINE_COMMANDS = ("dataset", "status", "cache", "export")


def _subcommand(argv: list[str] | None) -> str | None:
    """The subcommand named in ``argv`` (None: none, or a help request)."""
    args = sys.argv[1:] if argv is None else argv
    if any(a in ("-h", "--help") for a in args[:2]):
        return None
    return next((a for a in args if not a.startswith("-")), None)


def build_parser(argv: list[str] | None = None) -> argparse.ArgumentParser:
    """The CLI; with ``argv`` only the registered command it names is loaded (all of them for help)."""
    ap = argparse.ArgumentParser(prog="egozero", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("-v", "--verbose", action="store_true",
                    help="let third-party output through (native readers' logs, Dask's INFO logs)")
    sub = ap.add_subparsers(dest="cmd", required=True)

    p = sub.add_parser("dataset", help="build datasets/<task>/dataset.zarr through the cached DAG")
    _common(p)
    p.add_argument("--force", action="append", default=[], metavar="STAGE", help="recompute STAGE even if cached")
    p.add_argument("--only", default=None, metavar="STAGE", help="run STAGE and what it needs, nothing downstream")
    p.add_argument("--scheduler", default="local", help="local (default: LocalCluster), sync, or tcp://HOST:PORT")
    p.add_argument("--workers", type=int, default=None, help="LocalCluster workers (default: one per core)")
    p.add_argument("--worker-memory", default=None, metavar="SIZE",
                   help="a LocalCluster worker's memory limit, e.g. 2GB (default: the machine's memory / workers); "
                        "a worker past it is killed, its task retried, then reported failed")
    p.add_argument("--dry-run", action="store_true", help="say what would be computed and why")
    p.add_argument("--full", action="store_true",
                   help="plan every key even when nothing the run reads changed since the last clean run "
                        "(pipeline.uptodate)")
    p.add_argument("--no-record", dest="record", action="store_false", help="never record simulated demos on demand")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_dataset)

    p = sub.add_parser("status", help="per stage: cached, stale, failed episodes")
    _common(p)
    p.set_defaults(func=cmd_status)

    p = sub.add_parser("cache", help="run-cache maintenance")
    csub = p.add_subparsers(dest="cache_cmd", required=True)
    g = csub.add_parser("gc", help="delete entries no recent manifest references")
    g.add_argument("--root", default=None)
    g.add_argument("--keep-runs", type=int, default=1, help="keep what the last N manifests of each task reference")
    g.add_argument("--dry-run", action="store_true")
    g.set_defaults(func=cmd_cache_gc)

    from .commands import commands
    from .export import add_parser as add_export

    add_export(sub)
    wanted = _subcommand(argv)
    if wanted in ENGINE_COMMANDS:
        return ap
    for add in commands(wanted).values():  # record, train, eval, table, ... (entry points "egozero.commands")
        add(sub)
    return ap


def main(argv: list[str] | None = None) -> int:
    # headless rendering in this process too (the sync scheduler renders here; Dask workers get it from
    # executors.WORKER_ENV): without it MuJoCo found no OpenGL context and a rollout aborted
    os.environ.setdefault("MUJOCO_GL", "egl")
    ap = build_parser(argv)
    args = ap.parse_args(argv)
    if args.verbose:
        from .quiet import set_verbose

        set_verbose(True)
    try:
        return int(args.func(args) or 0)
    except (FileNotFoundError, ValueError, KeyError, RuntimeError) as e:
        print(f"egozero: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
