"""Which step the pipeline runs next, from the manifest alone (pure: no files, no GPU).

Order (issue 23): Stage-I experts below goal in data-weight order (``hsi`` carries 0.45 of the data weight,
then the four object experts, then ``locomotion``), then Stage II from all six, then the Stage-III tasks
``navigation``, ``relocation``, ``compositional``, then the baselines of Table 1 (issue 31 §5):
``baseline/tokenhsi-<task>`` per task (TokenHSI-style is trained per task) and ``baseline/maskedmimic`` once
(distilled from the experts, evaluated zero-shot on every task). An expert that has had ``max_expert_gpu_s``
GPU-seconds without reaching its goal is *capped*: the pipeline moves on and says so (its policy still feeds
Stage II).

Budget parity: a baseline trains for as many seconds as CHIP's counterpart trained (``chip_budget_s``):
``tokenhsi-<task>`` as CHIP's ``stage3/<task>``, ``maskedmimic`` as CHIP's ``stage2/stage2`` (the task-agnostic
distillation from the same experts: what MaskedMimic is). It is blocked until that CHIP record has a finished
run. The baselines have no ``resume=``: every baseline run starts from scratch and must train the whole budget in
one run (``baseline_status``); it is planned again only if its last run was partial or short, or CHIP's
counterpart has trained longer since (then a fresh run with the larger budget replaces it).
"""

from __future__ import annotations

from dataclasses import dataclass

from chip.motion.categories import EXPERTS, SOURCE_WEIGHTS
from chip.pipeline.manifest import Manifest

STAGE1_GOAL = {"success_rate": 0.90, "mpjpe_m": 0.08}  # per expert, on its own clips (issue 23 §3)
STAGE3_TASKS = ("navigation", "relocation", "compositional")
STAGE3_GOAL_SUCCESS = {"navigation": 0.901, "relocation": 0.882, "compositional": 0.714}  # paper, Table 1 CHIP
STAGE2_GOAL = {"success_ratio": 0.90, "mpjpe_ratio": 1.2}  # student vs each teacher (issue 23 §3)
BASELINE = "baseline"  # the ``stage`` of a baseline record and step (key ``baseline/<name>``)
BUDGET_SLACK_S = 5.0  # a baseline run this close to its budget has spent it (stop and measurement jitter)


@dataclass(frozen=True)
class BaselineSpec:
    name: str  # ``tokenhsi-<task>`` or ``maskedmimic``
    method: str  # one of chip.baselines.METHODS
    tasks: tuple[str, ...]  # the tasks it is evaluated on
    budget_from: tuple[int, str]  # (stage, name) of the CHIP record whose training seconds it gets


BASELINES = {
    s.name: s
    for s in (
        *(BaselineSpec(f"tokenhsi-{t}", "tokenhsi", (t,), (3, t)) for t in STAGE3_TASKS),
        BaselineSpec("maskedmimic", "maskedmimic", STAGE3_TASKS, (2, "stage2")),
    )
}


@dataclass(frozen=True)
class Step:
    stage: int | str  # 1, 2, 3 or BASELINE
    name: str  # expert, "stage2", a task or a baseline (BASELINES)
    why: str  # one line: why this step is next
    budget_s: float = 0.0  # a baseline: the training seconds it must get in one run (CHIP's, ``chip_budget_s``)

    @property
    def key(self) -> str:
        return Manifest.key(self.stage, self.name)


def expert_order() -> list[str]:
    """Experts by their categories' summed source weight, heaviest first (ties: category-table order)."""
    weight = {e: sum(SOURCE_WEIGHTS[c] for c in cats) for e, cats in EXPERTS.items()}
    return sorted(EXPERTS, key=lambda e: -round(weight[e], 9))  # sorted is stable: table order breaks ties


def stage1_at_goal(ev: dict | None) -> bool:
    return (
        bool(ev)
        and ev.get("success_rate", 0.0) >= STAGE1_GOAL["success_rate"]
        and ev.get("mpjpe_m", float("inf")) <= STAGE1_GOAL["mpjpe_m"]
    )


def stage3_at_goal(task: str, ev: dict | None) -> bool:
    return bool(ev) and ev.get("success_rate", 0.0) >= STAGE3_GOAL_SUCCESS[task]


def run_train_seconds(run: dict) -> float:
    """Training seconds of one manifest run (``train_seconds``; older runs without it: their ``gpu_seconds``,
    which also counts their evaluation)."""
    return float(run.get("train_seconds", run.get("gpu_seconds", 0.0)))


def chip_budget_s(rec: dict | None) -> float | None:
    """The training seconds of CHIP's finished runs of ``rec`` (partial runs not counted); None: no finished run."""
    runs = [r for r in (rec or {}).get("runs", []) if not r.get("partial")]
    return round(sum(run_train_seconds(r) for r in runs), 1) if runs else None


def baseline_status(rec: dict | None, budget: float) -> tuple[bool, str]:
    """(budget spent, one line): spent iff the last run is finished and trained ``budget`` (± ``BUDGET_SLACK_S``)
    from scratch. Every baseline run starts from scratch (no ``resume=``), so only the last run counts."""
    runs = (rec or {}).get("runs", [])
    if not runs:
        return False, f"untrained; budget {budget:.0f} s"
    last, trained = runs[-1], run_train_seconds(runs[-1])
    if last.get("partial"):
        return False, f"last run cut off after {trained:.0f} of {budget:.0f} s (partial); starts over (no resume)"
    if trained < budget - BUDGET_SLACK_S:
        return False, f"last run trained {trained:.0f} of {budget:.0f} s; starts over (no resume)"
    return True, f"budget spent ({trained:.0f} of {budget:.0f} s in one run)"


def _describe(ev: dict | None) -> str:
    if not ev:
        return "no evaluation yet"
    return f"success {ev.get('success_rate', 0.0):.1%}, MPJPE {ev.get('mpjpe_m', float('nan')):.3f} m"


def plan(
    manifest: Manifest, max_expert_gpu_s: float = 3600.0, only: tuple[str, ...] = (), skip: tuple[str, ...] = ()
) -> tuple[list[Step], list[str]]:
    """(steps in the order they should run, notes on what is done, capped or blocked).

    ``only`` / ``skip``: step keys (``stage1/hsi``) or stages (``stage1``) to restrict the plan to / leave out.
    """

    def wanted(key: str) -> bool:
        stage = key.split("/")[0]
        return (not only or key in only or stage in only) and key not in skip and stage not in skip

    steps, notes = [], []
    experts_ready = True
    for e in expert_order():
        rec = manifest.get(1, e) or {}
        ev, spent = rec.get("eval"), float(rec.get("gpu_seconds", 0.0))
        if stage1_at_goal(ev):
            notes.append(f"stage1/{e}: at goal ({_describe(ev)})")
        elif spent >= max_expert_gpu_s:
            notes.append(f"stage1/{e}: capped after {spent:.0f} GPU-s below goal ({_describe(ev)})")
        else:
            experts_ready = False
            if wanted(f"stage1/{e}"):
                why = "untrained" if not rec.get("files", {}).get("policy") else f"below goal: {_describe(ev)}"
                steps.append(Step(1, e, f"{why}; {spent:.0f} GPU-s so far"))
    s2 = manifest.get(2, "stage2") or {}
    s2_done = bool(s2.get("at_goal"))
    if not experts_ready:
        notes.append("stage2/stage2: blocked until every expert is at goal or capped")
    elif s2_done:
        notes.append("stage2/stage2: at goal")
    elif wanted("stage2/stage2"):
        steps.append(
            Step(
                2,
                "stage2",
                "all six experts at goal or capped; "
                + ("continuing" if s2.get("files", {}).get("policy") else "not trained"),
            )
        )
    for task in STAGE3_TASKS:
        rec = manifest.get(3, task) or {}
        if not s2.get("files", {}).get("policy"):
            notes.append(f"stage3/{task}: blocked until Stage II is trained")
        elif stage3_at_goal(task, rec.get("eval")):
            notes.append(f"stage3/{task}: at goal ({_describe(rec.get('eval'))})")
        elif wanted(f"stage3/{task}"):
            steps.append(
                Step(3, task, f"below the paper's {STAGE3_GOAL_SUCCESS[task]:.1%}: {_describe(rec.get('eval'))}")
            )
    for spec in BASELINES.values():
        key, src = Manifest.key(BASELINE, spec.name), Manifest.key(*spec.budget_from)
        budget = chip_budget_s(manifest.get(*spec.budget_from))
        if budget is None:
            notes.append(f"{key}: blocked until CHIP's {src} has a finished run (its training seconds are the budget)")
            continue
        spent, why = baseline_status(manifest.get(BASELINE, spec.name), budget)
        if spent:
            notes.append(f"{key}: {why} (CHIP's {src})")
        elif wanted(key):
            steps.append(Step(BASELINE, spec.name, f"{why} (CHIP's {src})", budget))
    return steps, notes
