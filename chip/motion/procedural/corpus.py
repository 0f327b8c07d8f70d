"""Build the procedural corpus: generate clips in parallel, quality-gate them, write npz + yaml + statistics.

Layout written under ``out``: ``<category>/<category>_<index>.npz``, ``corpus.yaml`` (sources with weights
and paths, read by ``chip.motion.library``), ``stats.md`` / ``stats.json`` (the paper's data-statistics
table) and ``quality.json`` (per-clip metrics, regenerations and drops).

The corpus is built whole in a hidden sibling ``.<out>.build.<pid>`` and swapped in at the end
(``swap_in``): killed midway, ``out`` still holds the previous corpus, complete, and the leftover build is
removed at the next start (``clean_stale_builds``). A build replaces ``out`` whole, so it refuses an ``out``
that holds anything a build did not write (``foreign_entries``), except the non-procedural sources its
``corpus.yaml`` lists (``kept_sources``, e.g. ``real_locomotion`` of ``scripts/fetch_real_motions.py``): their
folders are copied into the new build and their entries (weight, ``heldout`` list, provenance) kept, after the
procedural ones, in the new ``corpus.yaml``.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import re
import shutil
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml
from tqdm import tqdm

from chip.motion.categories import CATEGORIES, HAS_OBJECT, HAS_SCENE, SOURCE_WEIGHTS, category_index
from chip.motion.fingerprint import HASH_KEY, record_fingerprint
from chip.utils.checkpoint import OutputExists, WriteFailed, check_writable_dir, pid_alive

# Clips per category at --scale 1; source weights, object and scene flags come from the category table.
DEFAULT_COUNTS = {
    "locomotion": 6,
    "box_transport": 40,
    "scene": 120,
    "trashcan": 30,
    "plasticbox": 30,
    "largetable": 30,
    "woodchair": 30,
}
WEIGHTS = SOURCE_WEIGHTS  # the paper's source weights (objects share 0.45 equally)
MAX_ATTEMPTS = 3


@dataclass
class Job:
    category: str
    index: int
    seed: int
    out: str


def _run_job(job: Job) -> dict:
    """Generate one clip (up to MAX_ATTEMPTS tries until it passes quality); returns its record."""
    from chip.motion.procedural.generators import GENERATORS
    from chip.motion.procedural.quality import check_clip_quality

    record = {"category": job.category, "index": job.index, "attempts": []}
    for attempt in range(MAX_ATTEMPTS):
        rng = np.random.default_rng([job.seed, category_index(job.category), job.index, attempt])
        t0 = time.time()
        try:
            clip = GENERATORS[job.category](rng)
        except Exception as err:  # a planner dead end: try another seed, and report it
            record["attempts"].append({"error": f"{type(err).__name__}: {err}"})
            continue
        metrics = check_clip_quality(clip)
        metrics["gen_s"] = round(time.time() - t0, 2)
        record["attempts"].append(metrics)
        if metrics["passed"]:
            name = f"{job.category}_{job.index:04d}"
            clip = clip.replace(name=name)
            path = clip.save(Path(job.out) / job.category / f"{name}.npz")
            record.update(path=str(path), duration=clip.duration, scene_id=clip.scene_id)
            return record
    record["dropped"] = True
    return record


def make_jobs(out: Path, scale: float, seed: int, counts: dict[str, int] | None = None) -> list[Job]:
    """One job per clip; ``scale`` multiplies the per-category counts (at least one clip each)."""
    counts = DEFAULT_COUNTS if counts is None else counts
    jobs = [Job(c, i, seed, str(out)) for c, n in counts.items() for i in range(max(1, round(n * scale)))]
    return sorted(jobs, key=lambda j: -int(j.category == "scene"))  # long scene clips first


OUTPUT_FILES = ("corpus.yaml", "stats.md", "stats.json", "quality.json")
_HIDDEN_TMP = re.compile(r"^\..+\.\d+\.tmp$")  # temp files of killed atomic writes (removed by make_data)


def kept_sources(out: Path) -> list[dict]:
    """The non-procedural sources of ``out/corpus.yaml`` (name not a category, or a path a build does not
    write), each a folder ``<name>/`` directly under ``out``, as their yaml entries; [] without a readable yaml.

    A listed source whose path is not a plain sub-folder of ``out`` (a single file, a nested or outside path,
    one inside a category folder) raises ``OutputExists``: a rebuild could not keep it whole."""
    path = out / "corpus.yaml"
    try:
        spec = yaml.safe_load(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, yaml.YAMLError):
        return []  # unreadable: nothing is kept, and foreign_entries names the folders
    entries = spec.get("sources") if isinstance(spec, dict) else None
    kept = []
    for i, e in enumerate(entries if isinstance(entries, list) else []):
        if not isinstance(e, dict) or (e.get("name") in CATEGORIES and e.get("path") == f"{e.get('name')}/"):
            continue  # a procedural source: rebuilt
        folder = str(e.get("path", "")).rstrip("/")
        if (
            not folder
            or "/" in folder
            or folder in (".", "..")
            or folder in CATEGORIES
            or folder in OUTPUT_FILES
            or folder.startswith(".")
            or not (out / folder).is_dir()
            or (out / folder).is_symlink()
        ):
            raise OutputExists(
                f"{path}: field 'sources[{i}].path': {e.get('path')!r} is not a plain folder of "
                f"{out} a rebuild can keep (expected '<name>/' beside the category folders); move "
                "it or pass another --out"
            )
        kept.append(e)
    return kept


def foreign_entries(out: Path, keep: tuple[str, ...] = ()) -> list[str]:
    """Entries of an existing corpus directory that no build writes (a build replaces ``out`` whole); the
    folders in ``keep`` (``kept_sources``) are carried over, so they are not foreign."""
    foreign = []
    for p in sorted(out.iterdir()):
        if _HIDDEN_TMP.match(p.name) or (p.name in OUTPUT_FILES and p.is_file() and not p.is_symlink()):
            continue
        if p.name in keep:
            continue
        if p.name in CATEGORIES and p.is_dir() and not p.is_symlink():
            clip = re.compile(rf"^{p.name}_\d+\.npz$")
            foreign += [
                f"{p.name}/{q.name}"
                for q in sorted(p.iterdir())
                if not (_HIDDEN_TMP.match(q.name) or (clip.match(q.name) and q.is_file()))
            ]
            continue
        foreign.append(p.name)
    return foreign


def _sibling(out: Path, what: str, pid: int | None = None) -> Path:
    return out.parent / f".{out.name}.{what}.{os.getpid() if pid is None else pid}"


def clean_stale_builds(out: Path) -> list[str]:
    """Remove builds of killed runs next to ``out``; restore a corpus a killed swap had moved aside."""
    done = []
    for p in sorted(out.parent.glob(f".{out.name}.*.*")):
        m = re.fullmatch(rf"\.{re.escape(out.name)}\.(build|old)\.(\d+)", p.name)
        if not m or not p.is_dir() or pid_alive(int(m.group(2))):
            continue
        if m.group(1) == "old" and not out.exists():  # killed between the two renames of swap_in
            os.rename(p, out)
            done.append(f"restored the previous corpus {out} from {p.name}")
        else:
            shutil.rmtree(p, ignore_errors=True)
            done.append(f"removed {p.name} left by a killed build")
    return done


def swap_in(build: Path, out: Path) -> None:
    """Replace ``out`` by the finished ``build`` (two renames on one file system, then delete the old one)."""
    old = _sibling(out, "old")
    if out.exists():
        os.rename(out, old)
    os.rename(build, out)  # killed between the renames: clean_stale_builds puts the old corpus back
    shutil.rmtree(old, ignore_errors=True)


def check_out(out: Path, keep: tuple[str, ...] = ()) -> None:
    """Refuse (one line) an ``--out`` that is a file, holds foreign files (besides the kept source folders
    ``keep``), or whose parent is not writable."""
    if out.exists() and not out.is_dir():
        raise OutputExists(f"--out {out} is a file; pass a directory for the corpus")
    if out.is_dir() and (foreign := foreign_entries(out, keep)):
        shown = ", ".join(foreign[:5]) + (f", ... ({len(foreign)} entries)" if len(foreign) > 5 else "")
        raise OutputExists(
            f"--out {out} holds files a corpus build did not write ({shown}); a build replaces "
            "the directory whole: pass another --out or move them"
        )
    check_writable_dir(out.parent, "--out's parent directory")  # the build and the swap happen there
    if out.is_dir() and not os.access(out, os.W_OK):
        raise WriteFailed(13, f"--out {out} is not writable")


def build_corpus(
    out: str | Path, scale: float = 1.0, seed: int = 0, workers: int = 2, counts: dict[str, int] | None = None
) -> dict:
    """Generate the corpus into ``out`` (built aside, swapped in whole at the end); returns the statistics
    dict (also written as stats.json/.md)."""
    shown = Path(out)  # paths in quality.json as the caller named them
    out = Path(os.path.abspath(out))
    for line in clean_stale_builds(out):
        print(f"[corpus] {line}")
    kept = kept_sources(out) if out.is_dir() else []
    keep = tuple(str(e["path"]).rstrip("/") for e in kept)
    check_out(out, keep)
    build = _sibling(out, "build")
    shutil.rmtree(build, ignore_errors=True)
    build.mkdir()
    try:
        for folder in keep:  # copied, not moved: killed midway, the old corpus still holds them
            shutil.copytree(out / folder, build / folder, symlinks=True)
            print(f"[corpus] kept the non-procedural source folder {folder}/ of the previous corpus.yaml")
        jobs = make_jobs(build, scale, seed, counts)
        records = []
        if workers > 1:
            with mp.get_context("spawn").Pool(workers) as pool:
                for rec in tqdm(pool.imap_unordered(_run_job, jobs), total=len(jobs), desc="corpus"):
                    records.append(rec)
        else:
            for job in tqdm(jobs, desc="corpus"):
                records.append(_run_job(job))
        for rec in records:
            if "path" in rec:
                rec["path"] = str(shown / Path(rec["path"]).relative_to(build))
        records.sort(key=lambda r: (category_index(r["category"]), r["index"]))
        stats = corpus_stats(records)
        write_outputs(build, records, stats, kept)
        stats[HASH_KEY] = record_fingerprint(build)  # paths are relative: the same hash once swapped in
        swap_in(build, out)
    except BaseException:  # an error or Ctrl-C: the previous corpus stays, the partial build goes
        shutil.rmtree(build, ignore_errors=True)
        raise
    return stats


def corpus_stats(records: list[dict]) -> dict:
    """Per-category files, weight, average / total length, object / scene flags, regenerated and dropped."""
    rows = {}
    for cat in CATEGORIES:
        recs = [r for r in records if r["category"] == cat]
        if not recs:
            continue
        kept = [r for r in recs if "path" in r]
        dur = [r["duration"] for r in kept]
        rows[cat] = {
            "files": len(kept),
            "weight": WEIGHTS[cat],
            "avg_len_s": float(np.mean(dur)) if dur else 0.0,
            "has_object": HAS_OBJECT[cat],
            "has_scene": HAS_SCENE[cat],
            "total_h": float(np.sum(dur)) / 3600.0,
            "regenerated": sum(len(r["attempts"]) > 1 for r in kept),
            "dropped": sum(bool(r.get("dropped")) for r in recs),
        }
    files = sum(r["files"] for r in rows.values())
    total_s = sum(r["total_h"] for r in rows.values()) * 3600.0
    total = {"files": files, "weight": sum(r["weight"] for r in rows.values()), "total_h": total_s / 3600.0}
    total["avg_len_s"] = total_s / max(files, 1)
    total["dropped"] = sum(r["dropped"] for r in rows.values())
    total["regenerated"] = sum(r["regenerated"] for r in rows.values())
    return {"sources": rows, "total": total}


def stats_markdown(stats: dict) -> str:
    """The paper's data-statistics table (markdown)."""
    yn = {True: "Yes", False: "No"}
    lines = [
        "| Data source | Files | Weight | Avg. Len. (s) | Has Object | Has Scene | Total Len. (h) |",
        "|---|---:|---:|---:|:---:|:---:|---:|",
    ]
    for cat, r in stats["sources"].items():
        lines.append(
            f"| `{cat}` | {r['files']} | {r['weight']:.4g} | {r['avg_len_s']:.2f} | {yn[r['has_object']]} "
            f"| {yn[r['has_scene']]} | {r['total_h']:.2f} |"
        )
    t = stats["total"]
    lines.append(f"| Total | {t['files']} | {t['weight']:.2f} | {t['avg_len_s']:.2f} | -- | -- | {t['total_h']:.2f} |")
    lines.append("")
    lines.append(f"Regenerated after a failed quality check: {t['regenerated']}; dropped: {t['dropped']}.")
    return "\n".join(lines) + "\n"


def write_outputs(out: Path, records: list[dict], stats: dict, kept: list[dict] = ()) -> None:
    """corpus.yaml (procedural sources, then the ``kept`` entries unchanged), stats.md, stats.json,
    quality.json (each written atomically)."""
    sources = [
        {"name": cat, "path": f"{cat}/", "weight": r["weight"], "files": r["files"]}
        for cat, r in stats["sources"].items()
        if r["files"] > 0
    ] + [dict(e) for e in kept]
    from chip.utils.checkpoint import atomic_write_text

    atomic_write_text(out / "corpus.yaml", yaml.safe_dump({"sources": sources}, sort_keys=False))
    atomic_write_text(out / "stats.json", json.dumps(stats, indent=2))
    atomic_write_text(out / "stats.md", stats_markdown(stats))
    atomic_write_text(out / "quality.json", json.dumps(records, indent=1, default=float))
