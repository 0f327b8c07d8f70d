"""The paper's Tables 1–3 on this project's tasks, rendered from eval JSON reports (``scripts/tables.py``).

A *run* is one evaluated configuration: its train command(s) and its eval command per seed, whose report goes to
``<results_dir>/<run id>_s<seed>.json`` (the Stage-III report: ``chip.stages.stage3.evaluate`` /
``chip.baselines.stage.evaluate``). A table cell group is a (row, task) pair naming one run; the same run may fill
cells of several tables (CHIP's navigation run: Table 1, Table 2 in-distribution, Table 3 "full"). Seeds are
pooled: episodes add up, Succ has a 95 % Wilson interval over all of them, Dist/Coll/Fail are episode means.
A run without reports is "not run" with the reason. Pure Python apart from reading the JSON files.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

MARKER = "<!-- chip.tables: written by scripts/tables.py; edit chip/baselines/tables.py, not this file -->"
METRICS = {
    "succ": ("Succ. ↑", "succ_pct", "{:.1f}"),
    "dist": ("Dist. ↓", "dist_m", "{:.2f}"),
    "coll": ("Coll. ↓", "coll", "{:.2f}"),
    "fail": ("Fail. ↓", "fail_pct", "{:.1f}"),
}
TASK_NAMES = {"navigation": "Scene Nav.", "relocation": "Object Reloc.", "compositional": "Compositional"}
ITERATIONS = 1000  # Stage III's default; each baseline gets the same number (its GPU minutes: the runner's job)


@dataclass(frozen=True)
class Run:
    id: str
    task: str
    split: str
    train: tuple[str, ...]  # templates: {seed}
    eval: str  # template: {seed}, {output}


@dataclass(frozen=True)
class Table:
    title: str
    columns: dict[str, tuple[str, ...]]  # task -> metrics of METRICS
    rows: tuple[tuple[str, dict[str, str]], ...]  # (row label, {task: run id})
    note: str = ""


def _eval(task: str, split: str, checkpoint: str) -> str:
    return f"python scripts/eval.py task={task} {checkpoint} split={split} seed={{seed}} output={{output}}"


def chip_runs(task: str, stage2: str, iterations: int, last: str) -> dict[str, Run]:
    """CHIP's runs of one task: full, without the KL (kl_coef 0), without the prior's context; Table 2's held-out
    evaluations for navigation and compositional."""
    out = {}
    for variant, extra in (
        ("chip", ""),
        ("chip_kl0", " post_training.kl_coef=0"),
        ("chip_uncond", " post_training.prior_context=false"),
    ):
        d = f"runs/tables/{variant}_{task}_s{{seed}}"
        train = (
            f"python scripts/train.py stage=3 task={task} prior_checkpoint={stage2} max_iterations={iterations}"
            f" seed={{seed}} run_dir={d}{extra}",
        )
        heldout = variant == "chip" and task != "relocation"  # Table 2: navigation and compositional
        for split in ("train", "heldout") if heldout else ("train",):
            rid = f"{variant}_{task}" + ("_heldout" if split == "heldout" else "")
            out[rid] = Run(rid, task, split, train, _eval(task, split, f"checkpoint={d}/{last}"))
    return out


def runs(stage2: str = "$STAGE2", iterations: int = ITERATIONS) -> dict[str, Run]:
    """Every run of the tables; ``stage2``: the Stage-II checkpoint CHIP's runs start from."""
    last = f"model_{iterations - 1}.pt"
    out: dict[str, Run] = {}
    mm_dir = "runs/tables/maskedmimic_s{seed}"
    mm_train = (
        f"python scripts/train.py stage=baseline method=maskedmimic experts=checkpoints corpus=data/corpus "
        f"max_iterations={iterations} seed={{seed}} run_dir={mm_dir}",
    )
    for task in TASK_NAMES:
        tok = f"runs/tables/tokenhsi_{task}_s{{seed}}"
        tok_train = (
            f"python scripts/train.py stage=baseline method=tokenhsi task={task} corpus=data/corpus "
            f"max_iterations={iterations} seed={{seed}} run_dir={tok}",
        )
        out[f"tokenhsi_{task}"] = Run(
            f"tokenhsi_{task}", task, "train", tok_train, _eval(task, "train", f"checkpoint={tok}/{last}")
        )
        out[f"maskedmimic_{task}"] = Run(
            f"maskedmimic_{task}", task, "train", mm_train, _eval(task, "train", f"checkpoint={mm_dir}/{last}")
        )
        out.update(chip_runs(task, stage2, iterations, last))
        out[f"prior_{task}"] = Run(
            f"prior_{task}", task, "train", (), _eval(task, "train", f"stage=3 prior_checkpoint={stage2}")
        )
    return out


def tables() -> tuple[Table, ...]:
    all4, three = ("succ", "dist", "coll", "fail"), ("succ", "dist", "fail")
    t1 = Table(
        "Table 1: heterogeneous and compositional tasks (in-distribution rooms)",
        {"navigation": all4, "relocation": three, "compositional": all4},
        tuple(
            (label, {t: f"{key}_{t}" for t in TASK_NAMES})
            for label, key in (("TokenHSI-style", "tokenhsi"), ("MaskedMimic-style", "maskedmimic"), ("CHIP", "chip"))
        ),
        "TokenHSI-style: one policy trained per task; MaskedMimic-style: one task-agnostic policy, zero-shot.",
    )
    t2 = Table(
        "Table 2: CHIP in-distribution vs the 10 held-out rooms (100 episodes per room–task pair)",
        {"navigation": ("succ", "fail"), "compositional": ("succ", "fail")},
        (
            ("In-distribution (40 rooms)", {t: f"chip_{t}" for t in ("navigation", "compositional")}),
            ("Held-out (10 rooms)", {t: f"chip_{t}_heldout" for t in ("navigation", "compositional")}),
        ),
    )
    t3 = Table(
        "Table 3: component-wise ablation of CHIP (success rates)",
        {t: ("succ",) for t in TASK_NAMES},
        tuple(
            (label, {t: f"{key}_{t}" for t in TASK_NAMES})
            for label, key in (
                ("Pretrained prior only (no RL)", "prior"),
                ("w/o prior reg. (kl_coef=0)", "chip_kl0"),
                ("w/o context prior (unconditional prior in the KL)", "chip_uncond"),
                ("Full", "chip"),
            )
        ),
    )
    return t1, t2, t3


# ------------------------------------------------------------------------------------------- statistics
def wilson(k: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """95 % Wilson score interval of k successes in n trials (fractions); (0, 1) for n = 0."""
    if n <= 0:
        return 0.0, 1.0
    p, z2 = k / n, z * z
    center = (p + z2 / (2 * n)) / (1 + z2 / n)
    half = z * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n)) / (1 + z2 / n)
    return max(0.0, center - half), min(1.0, center + half)


def successes(report: dict) -> int:
    """Successful episodes of a report (its episode rows, else its summary)."""
    rows = report.get("episodes")
    if rows:
        return sum(bool(r["success"]) for r in rows)
    s = report["summary"]
    return round(s["succ_pct"] * s["episodes"] / 100.0)


def pool(reports: list[dict]) -> dict:
    """Episodes, successes, Succ % with its Wilson interval, and the episode means of Dist/Coll/Fail."""
    n = sum(r["summary"]["episodes"] for r in reports)
    k = sum(successes(r) for r in reports)
    mean = lambda key: sum(r["summary"][key] * r["summary"]["episodes"] for r in reports) / max(n, 1)  # noqa: E731
    lo, hi = wilson(k, n)
    return {
        "episodes": n,
        "successes": k,
        "succ_pct": 100.0 * k / max(n, 1),
        "succ_ci": (100 * lo, 100 * hi),
        "dist_m": mean("dist_m"),
        "coll": mean("coll"),
        "fail_pct": mean("fail_pct"),
        "devices": sorted({str(r.get("device", "?")) for r in reports}),
        "protocols": sorted({str(r.get("protocol", "?")) for r in reports}),
    }


# ------------------------------------------------------------------------------------------- rendering
def report_path(results_dir: Path, run_id: str, seed: int) -> Path:
    return Path(results_dir) / f"{run_id}_s{seed}.json"


def load_reports(results_dir: Path, run: Run, seeds: tuple[int, ...]) -> dict[int, dict]:
    """{seed: report} of the seeds whose report exists (checked: its task and split are the run's)."""
    out = {}
    for s in seeds:
        p = report_path(results_dir, run.id, s)
        if p.is_file():
            rep = json.loads(p.read_text())
            if rep.get("task") != run.task or rep.get("split") != run.split:
                raise ValueError(
                    f"{p}: a report of task={rep.get('task')} split={rep.get('split')}, expected "
                    f"task={run.task} split={run.split}"
                )
            out[s] = rep
    return out


def render(
    results_dir: str | Path,
    seeds: tuple[int, ...] = (0,),
    reason: str = "no GPU hold yet",
    stage2: str = "$STAGE2",
    iterations: int = ITERATIONS,
) -> str:
    """The markdown of Tables 1–3 and, per run, its commands, device, seeds, episodes and Succ interval."""
    results_dir, all_runs = Path(results_dir), runs(stage2, iterations)
    cache = {rid: load_reports(results_dir, all_runs[rid], seeds) for rid in all_runs}
    refs: dict[str, int] = {}
    lines = [
        MARKER,
        "# Results: Tables 1–3",
        "",
        f"Rendered by `python scripts/tables.py results_dir={results_dir} seeds={','.join(map(str, seeds))}` "
        "from the eval reports `<results_dir>/<run>_s<seed>.json`. Each value cell carries its run's "
        "reference `[rN]`; the runs (commands, device, seeds, episodes, 95 % Wilson interval of Succ.) are "
        "listed below the tables. `$STAGE2` is the Stage-II checkpoint (the pipeline joins the committed "
        "parts into `$WORK/stage2_prior.pt`); `{output}` in an eval command is "
        "`<results_dir>/<run>_s<seed>.json`.",
        "",
    ]
    for t in tables():
        lines += table_lines(t, cache, refs)
    lines += ["## Runs", ""]
    for rid, ref in refs.items():
        lines += run_lines(results_dir, all_runs[rid], ref, cache[rid], seeds, reason)
    return "\n".join(lines)


def table_lines(t: Table, cache: dict[str, dict[int, dict]], refs: dict[str, int]) -> list[str]:
    """One table's markdown: a row per method, each value cell with its run's reference ``[rN]`` (a run not
    yet in ``refs`` gets the next number)."""
    head = ["Method"] + [f"{TASK_NAMES[task]}: {METRICS[m][0]}" for task, ms in t.columns.items() for m in ms]
    lines = [f"## {t.title}", "", "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for label, by_task in t.rows:
        cells = [label]
        for task, ms in t.columns.items():
            rid = by_task[task]
            ref = refs.setdefault(rid, len(refs) + 1)
            got = cache[rid]
            if not got:
                cells += [f"not run [r{ref}]"] + [""] * (len(ms) - 1)
                continue
            p = pool(list(got.values()))
            for m in ms:
                _, key, fmt = METRICS[m]
                text = fmt.format(p[key])
                if m == "succ":
                    text += " ({:.1f}–{:.1f})".format(*p["succ_ci"])
                cells.append(text + (f" [r{ref}]" if m == ms[0] else ""))
        lines.append("| " + " | ".join(cells) + " |")
    return lines + ([""] + [t.note] if t.note else []) + [""]


def run_lines(
    results_dir: Path, run: Run, ref: int, got: dict[int, dict], seeds: tuple[int, ...], reason: str
) -> list[str]:
    """The ``## Runs`` entry of ``run`` (reference ``[r<ref>]``): its result or why not run, its commands."""
    lines = [f"**[r{ref}] `{run.id}`** — task={run.task}, split={run.split}, seeds {list(seeds)}"]
    if got:
        p = pool(list(got.values()))
        missing = [s for s in seeds if s not in got]
        tail = f"; seeds {missing} not run ({reason})" if missing else ""
        devices, protocols, (lo, hi) = ", ".join(p["devices"]), "; ".join(p["protocols"]), p["succ_ci"]
        lines.append(
            f"- result: {p['episodes']} episodes over seeds {sorted(got)} on {devices} ({protocols}); "
            f"Succ. {p['succ_pct']:.1f} % (95 % Wilson {lo:.1f}–{hi:.1f} %, "
            f"{p['successes']}/{p['episodes']})" + tail
        )
    else:
        lines.append(f"- not run ({reason}); device, episodes and interval come with its reports")
    lines += [f"- train: `{cmd}`" for cmd in run.train]
    out = report_path(results_dir, run.id, 0).as_posix().replace("_s0.json", "_s{seed}.json")
    return lines + [f"- eval: `{run.eval.replace('{output}', out)}`", ""]
