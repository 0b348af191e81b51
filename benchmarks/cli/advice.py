"""What to type to fix a library error: the flags (or the command) that its fields point to.

The library raises errors that say what is wrong in its own terms and carry what would fix it as
fields (``agents.errors.FixableError``: ``path``, ``resumable``, ``overwritable``, ``conflicts``,
``setting``, ``stage``); only this module words them as ``slice-bench`` flags. Every command prints
the errors it catches with :func:`failure`::

    slice-bench collect: a dataset already exists at data/slicing; pass --overwrite to discard it and
    start again, or choose another --out
"""

from __future__ import annotations

from agents.errors import FixableError

RETRAIN_COMMANDS: dict[str, str] = {
    "detector": "slice-bench train-embedding --data DIR --out CKPT_DIR --stage detector",
    "embedding": "slice-bench train-embedding --data DIR --out CKPT_DIR --stage embedding",
    "length": "slice-bench train-embedding --data DIR --out CKPT_DIR --stage length",
    "forward": "slice-bench train-forward --data DIR --checkpoint CKPT_DIR",
}
"""The command that (re)writes each training stage's checkpoints."""
STAGE_COMMANDS: dict[str, str] = {
    "detector": "train-embedding",
    "embedding": "train-embedding",
    "length": "train-embedding",
    "forward": "train-forward",
}
"""The subcommand that trains each stage."""
OUTPUT_FLAGS: dict[str, str] = {
    "collect": "--out",
    "train-embedding": "--out",
    "train-forward": "--checkpoint",
    "run": "--out",
    "score": "--out",
    "tune": "--out",
}
"""The flag that names each writing command's output folder."""
READS_CHECKPOINT = ("train-forward", "eval-embedding", "eval-forward", "perf perception", "perf planner")
"""The commands that read a ``--checkpoint`` CKPT_DIR."""
FLAG_NAMES: dict[tuple[str, str], str] = {("score", "env_id"): "--env"}
"""``(command, setting) -> flag`` where the flag is not the setting's name with dashes."""


def flag(setting: str, command: str) -> str:
    """The flag that sets ``setting`` in ``slice-bench COMMAND``: a config field dotted from its root
    is ``--set ROOT.FIELD=...``, any other setting its own flag (``eval_episodes`` -> ``--eval-episodes``)."""
    if "." in setting:
        return f"`--set {setting}=...`"
    return FLAG_NAMES.get((command, setting), "--" + setting.replace("_", "-"))


def advice(err: BaseException, command: str) -> str:
    """What to type in ``slice-bench COMMAND`` to fix ``err``, from its fields; "" when they say nothing.

    Args:
        err: the error the library raised.
        command: the subcommand that got it (``"collect"``, ``"train-embedding"``, ``"perf planner"``, ...).
    """
    if not isinstance(err, FixableError):
        return ""
    if err.stage == "collect":
        return _dataset_advice(err, command)
    if err.stage is not None:
        return _stage_advice(err, err.stage, command)
    parts = []
    if err.setting is not None:
        parts.append(f"set {flag(err.setting, command)}")
    if err.path is not None and command in OUTPUT_FLAGS:
        parts.append(f"use another {OUTPUT_FLAGS[command]}")
        if err.resumable:
            parts.append("the same settings to resume it")
        elif not err.overwritable:
            parts.append("delete those files to rerun them")
    return ", or ".join(parts)


def failure(command: str, err: BaseException) -> str:
    """The line a command prints for ``err``: ``slice-bench COMMAND: MESSAGE; ADVICE``."""
    text = advice(err, command)
    return f"slice-bench {command}: {err}" + (f"; {text}" if text else "")


def _dataset_advice(err: FixableError, command: str) -> str:
    out = err.path
    if out is None:
        return ""
    if command == "collect":  # the dataset is this command's output
        if err.conflicts:
            return "resume with the same options, or pass --overwrite to discard it and start again"
        if err.resumable:
            more = ", or --overwrite to discard it and start again" if err.overwritable else ""
            return f"pass --resume to continue it{more}"
        if err.overwritable:
            return "pass --overwrite to discard it and start again, or choose another --out"
        return "choose another --out (or remove it)"
    collect = f"slice-bench collect --out {out}"
    if err.resumable:
        return f"rerun collect with --resume (`{collect} --resume`)"
    if err.overwritable:
        return f"recollect with `{collect} --overwrite`"
    return f"collect one with `{collect}`"


def _stage_advice(err: FixableError, stage: str, command: str) -> str:
    if STAGE_COMMANDS.get(stage) != command:
        retrain = RETRAIN_COMMANDS.get(stage, "")
        if not retrain:
            return ""
        text = f"retrain it with `{retrain}{' --overwrite' if err.overwritable else ''}`"
        if command in READS_CHECKPOINT and err.path is not None and not err.path.exists():
            text += ", or give the right --checkpoint"
        return text
    folder = f"another checkpoint folder ({OUTPUT_FLAGS[command]})"
    if err.setting is not None:
        setting = flag(err.setting, command)
        if err.resumable:
            return f"resume with another {setting}, or start again with --overwrite"
        return f"change {setting} and start again with --overwrite" if err.overwritable else f"change {setting}"
    if err.conflicts:
        same = "the same --data" if "data" in err.conflicts else "the same options"
        return f"resume with {same}, or start a new run with --overwrite or in {folder}"
    if err.resumable:
        return f"pass --resume to continue it, --overwrite to start again, or write to {folder}"
    only = f" --stage {stage}" if command == "train-embedding" else ""
    if err.overwritable:
        return f"train it again with{only} --overwrite"
    return f"train it first with{only} (or --stage all)" if only else "train it first"
