"""The command line of ``scripts/train.py`` and ``scripts/eval.py``: every user error is one line ``error: …``.

``main(mode, argv)``, in order, each step before anything heavier:
1. an argument that is not ``key=value`` (the tail of an unquoted path with spaces): say to quote it;
2. the stage: ``stage=N`` read with Hydra's own override parser (Hydra refuses an int as a config-group
   choice, so ``stage=2`` cannot be a group; ``STAGE_CONFIGS`` maps it to the stage's primary config); an unknown
   stage lists the valid ones; ``task=…`` without ``stage=`` means Stage III (``eval.py task=compositional``);
   a ``+key=value`` (Hydra adds the key silently) is refused, ``++key=value`` where ``key`` is not a field;
3. the composition, once, through Hydra's compose API: an unknown ``expert=`` / ``task=`` lists the files of
   its config group, an unknown field or a value of the wrong type names the field (Hydra's own report spans
   up to 13 lines);
4. fields the stages check only after loading checkpoints or building envs (Stage III's room ``split`` and
   ``scenes``: ``stage3_config.check_rooms``, which ``validate_stage3_*config`` run too), then ``chip.stages.run_cli``
   (its ``USER_ERRORS``: one line, exit 1) under ``hydra.main``.
``HYDRA_FULL_ERROR=1`` skips steps 3-4's one-liners (Hydra's full report and tracebacks); with Hydra flags
(``--cfg job``, ``-m``, ``-cn``) step 3 is left to Hydra.
"""

from __future__ import annotations

import os
import re
import sys

from chip.utils.config import ConfigError, bare_argument_error

STAGES = (1, 2, 3)
BASELINE = "baseline"  # train.py stage=baseline method=…: chip.baselines (its checkpoints: eval.py task=… checkpoint=)
STAGE_CONFIGS = {
    "train": {1: "train", 2: "train_stage2", 3: "train_stage3", BASELINE: "train_baseline"},
    "eval": {1: "eval", 2: "eval_stage2", 3: "eval_stage3"},
}
SCHEMAS = {
    "train": {1: "TrainConfig", 2: "Stage2Config", 3: "Stage3Config", BASELINE: "BaselineConfig"},
    "eval": {1: "EvalConfig", 2: "Stage2EvalConfig", 3: "Stage3EvalConfig"},
}


def fail(message: str) -> None:
    print(f"error: {message}", file=sys.stderr)
    sys.exit(1)


def full_error() -> bool:
    return os.environ.get("HYDRA_FULL_ERROR") == "1"


def parse_overrides(argv: list[str]) -> list:
    """The Hydra overrides among ``argv`` (flags and their values left out); ``ConfigError`` if one is malformed."""
    from hydra.core.override_parser.overrides_parser import OverridesParser
    from hydra.errors import OverrideParseException

    plain = [a for a in argv if "=" in a and not a.startswith("-")]  # flag values (--cfg job) have no "="
    parser = OverridesParser.create()
    try:
        return parser.parse_overrides(plain)
    except OverrideParseException as e:
        raise ConfigError(
            f"argument {e.override!r} is not a valid override ({e.message.splitlines()[0]}){quoting_hint(e.override)}"
        ) from None


def quoting_hint(override: str) -> str:
    """The hint of a malformed override: shell quoting only for a value with spaces or brackets (what the shell
    splits or globs); a character Hydra reads only inside its own quotes (``ö``, ``#``, ``=``): name it and the
    form that passes."""
    key, _, value = override.partition("=")
    if re.search(r"[\s\[\]{}()]", value):
        return "; quote a value with spaces or brackets, e.g. ppo.hidden_dims='[256,256]'"
    odd = sorted({c for c in value if not (c.isascii() and (c.isalnum() or c in "/-_.+:~@%$*?|\\"))})
    if odd and "'" not in value:
        return f"; Hydra reads {''.join(odd)!r} only inside quotes: pass {key}=\"'{value}'\""
    return ""


def choose_stage(overrides: list) -> int:
    """``stage=N`` of the overrides (1 without one; 3 when ``task=`` is given without ``stage=``)."""
    keys = {o.key_or_group: o for o in overrides}
    if "stage" not in keys:
        return 3 if "task" in keys else 1
    value = keys["stage"].value()
    if value == BASELINE:
        return BASELINE
    if isinstance(value, str) and value.isdigit():
        value = int(value)
    if isinstance(value, bool) or not isinstance(value, int) or value not in STAGES:  # 2.0 == 2: not a stage
        raise ConfigError(f"field 'stage': expected one of {list(STAGES)}, got {value!r}")
    return value


def added_key_error(overrides: list, mode: str, stage: int) -> str | None:
    """One line for a ``+key=value`` override (Hydra would add ``key`` to the config silently; ``+`` fails on a
    key that exists, so every accepted one is a key the stage never reads); ``hydra.*`` keys are Hydra's own."""
    for o in overrides:
        if o.is_add() and not o.key_or_group.startswith("hydra."):
            return (
                f"'{o.input_line}': '+' adds a new key to {describe(mode, stage)}, which the stage never reads; "
                f"set a field without '+' (`python scripts/{mode}.py stage={stage} --cfg job` prints every "
                "field)"
            )
    return None


def unknown_forced_key(cfg, overrides: list) -> str | None:
    """The first ``++key=value`` key absent from ``cfg`` (the composition without the ``++`` overrides)."""
    from omegaconf import OmegaConf

    missing = object()
    for o in overrides:
        if o.is_force_add() and not o.key_or_group.startswith("hydra."):
            if OmegaConf.select(cfg, o.key_or_group, default=missing) is missing:
                return o.key_or_group
    return None


def describe(mode: str, stage: int) -> str:
    return f"the stage-{stage} {mode} config ({SCHEMAS[mode][stage]})"


def composition_error(e: Exception, mode: str, stage: int) -> str:
    """One line for an exception of Hydra's ``compose``: the field, the value, what was expected."""
    from hydra.errors import MissingConfigException

    cause = e.__cause__
    first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
    if isinstance(e, MissingConfigException) and e.options and "/" in (e.missing_cfg_file or ""):
        group, value = e.missing_cfg_file.rsplit("/", 1)
        return f"field '{group}': expected one of {sorted(e.options)} (configs/{group}/*.yaml), got {value!r}"
    override = re.search(r"(?:Could not override|Error merging override) '?([^'\n]+)'?", str(e))
    arg = override.group(1) if override else None
    key = getattr(cause, "full_key", None) or (arg.split("=", 1)[0] if arg else None)
    if cause is None and "No match in the defaults list" in str(e):
        hint = " (a Stage-III field: pass stage=3)" if key == "task" else ""
        return f"'{key}' is not a field of {describe(mode, stage)}{hint}"
    if cause is not None and type(cause).__name__ in ("ConfigAttributeError", "ConfigKeyError"):
        return (
            f"'{key}' is not a field of {describe(mode, stage)}; check its spelling (`python scripts/{mode}.py "
            f"stage={stage} --cfg job` prints every field)"
        )
    if cause is not None and getattr(cause, "msg", None):
        return f"field '{key}': {cause.msg.strip().splitlines()[0]}"
    return first


def compose(config_name: str, overrides: list[str]):
    """Compose ``config_name`` with ``overrides`` as ``hydra.main`` will (Hydra's exceptions propagate)."""
    from hydra import compose as hydra_compose
    from hydra import initialize_config_dir

    from chip import CONFIGS_DIR

    with initialize_config_dir(config_dir=str(CONFIGS_DIR), version_base="1.3"):
        return hydra_compose(config_name=config_name, overrides=overrides)


def run_stage(cfg, mode: str) -> None:
    """The ``hydra.main`` task: the entry checks, then ``chip.stages.run_cli``."""
    from chip.stages import run_cli

    try:
        if cfg.stage in (3, BASELINE):
            from chip.stages.stage3_config import (
                check_rooms,  # validate_stage3_*_config's check, before loading
            )

            check_rooms(cfg, train=mode == "train")
    except ConfigError as e:
        if full_error():
            raise
        fail(str(e))
    run_cli(cfg, mode)


def chosen_stage(mode: str, argv: list[str]) -> tuple[list, str]:
    """The parsed overrides and the stage they pick; a bare argument, a bad override or ``eval.py
    stage=baseline`` is one ``error:`` line, before Hydra and before any heavy import."""
    if (problem := bare_argument_error(argv)) is not None:
        fail(problem)  # Hydra's "missing EQUAL" says nothing of quoting
    try:
        overrides = parse_overrides(argv)
        stage = choose_stage(overrides)
    except ConfigError as e:
        fail(str(e))
    if stage not in STAGE_CONFIGS[mode]:  # eval.py stage=baseline
        fail(
            "a baseline checkpoint is evaluated by Stage III's command: python scripts/eval.py task=TASK "
            "checkpoint=PATH"
        )
    return overrides, stage


def register_all() -> None:
    """Every structured config (Stages I-III, the baselines) in Hydra's ConfigStore."""
    from chip.stages.config import register_configs
    from chip.stages.stage3_config import register_stage3_configs

    register_configs()
    register_stage3_configs()
    from chip.baselines.config import register_baseline_configs

    register_baseline_configs()


def check_overrides(mode: str, stage: str, config_name: str, argv: list[str], overrides: list) -> None:
    """A key Hydra would add silently, or an override its composition refuses, is one ``error:`` line (the
    composition check only without Hydra flags and ``HYDRA_FULL_ERROR``)."""
    if (problem := added_key_error(overrides, mode, stage)) is not None:
        fail(problem)  # also under HYDRA_FULL_ERROR=1 and with Hydra flags: Hydra itself accepts it silently
    if full_error() or any(a.startswith("-") for a in argv):
        return
    try:
        compose(config_name, argv)
    except Exception as e:  # noqa: BLE001 - any composition failure is the user's override
        fail(composition_error(e, mode, stage))
    if any(o.is_force_add() for o in overrides):
        plain = [a for a in argv if not a.startswith("++")]
        if (key := unknown_forced_key(compose(config_name, plain), overrides)) is not None:
            fail(
                f"'{key}' is not a field of {describe(mode, stage)} ('++' adds it); check its spelling "
                f"(`python scripts/{mode}.py stage={stage} --cfg job` prints every field)"
            )


def main(mode: str, argv: list[str] | None = None) -> None:
    """``python scripts/{mode}.py ARGV`` (``mode``: 'train' or 'eval'); ``argv`` defaults to ``sys.argv[1:]``,
    and ``hydra.main`` reads ``sys.argv`` itself, so the two must agree."""
    argv = sys.argv[1:] if argv is None else argv
    overrides, stage = chosen_stage(mode, argv)
    config_name = STAGE_CONFIGS[mode][stage]

    import hydra

    from chip import CONFIGS_DIR

    register_all()
    check_overrides(mode, stage, config_name, argv, overrides)

    @hydra.main(version_base="1.3", config_path=str(CONFIGS_DIR), config_name=config_name)
    def task(cfg) -> None:
        run_stage(cfg, mode)

    task()
