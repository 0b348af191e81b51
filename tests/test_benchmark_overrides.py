"""The one override grammar: ``--set ROOT.FIELD=VALUE`` (JSON values), ``--config FILE``, and their precedence."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from types import ModuleType

import pytest

from agents.configs import ConfigError, apply_overrides, field_names
from agents.data import CollectConfig
from agents.training.forward import ForwardTrainConfig
from benchmarks.cli import collect, main, run, train_embedding
from benchmarks.cli.flags import int_in
from benchmarks.harness.presets import QUICK
from benchmarks.overrides import parse_value


def _args(command: ModuleType, argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    command.add_arguments(parser)
    return parser.parse_args(argv)


def _config_file(tmp_path: Path, tree: dict) -> str:
    path = tmp_path / "config.json"
    path.write_text(json.dumps(tree))
    return str(path)


def test_values_are_json_or_a_single_bare_word() -> None:
    assert parse_value("a.b", "3") == 3 and parse_value("a.b", "1e-3") == 1e-3 and parse_value("a.b", "true") is True
    assert parse_value("a.b", "[64, 64]") == [64, 64] and parse_value("a.b", '"two words"') == "two words"
    assert parse_value("a.b", "null") is None and parse_value("a.b", '{"pi": [64]}') == {"pi": [64]}
    for word in ("detector", "lin_1e-3", "runs/ckpt", "/tmp/x"):
        assert parse_value("a.b", word) == word
    with pytest.raises(
        ConfigError, match=r"--set a\.b=\[64, 64: VALUE is not JSON.*lists as \[64, 64\].*double quotes"
    ):
        parse_value("a.b", "[64, 64")
    for text in ("two words", "1e-3x", "", "-x"):
        with pytest.raises(ConfigError, match="VALUE is not JSON"):
            parse_value("a.b", text)
    with pytest.raises(ConfigError, match="write true .JSON., not True"):
        parse_value("a.b", "True")


def test_values_must_have_the_field_type() -> None:
    config = ForwardTrainConfig()
    assert apply_overrides(config, {"epochs": 3, "lr": 1}).epochs == 3  # an integer is a number
    with pytest.raises(ConfigError, match="ForwardTrainConfig.epochs takes an integer, not '3'"):
        apply_overrides(config, {"epochs": "3"})
    with pytest.raises(ConfigError, match="takes an integer, not 2.5"):
        apply_overrides(config, {"epochs": 2.5})
    with pytest.raises(ConfigError, match="finetune_embedding takes true or false, not 1"):
        apply_overrides(config, {"finetune_embedding": 1})
    with pytest.raises(ConfigError, match="has no field 'epoch' .in 'epoch'.; fields: epochs"):
        apply_overrides(config, {"epoch": 3})
    collect_config = apply_overrides(CollectConfig(), {"cucumber_slices": [2, 4]})
    assert collect_config.cucumber_slices == (2, 4)  # a list for a tuple field becomes a tuple


def test_a_named_flag_beats_the_file_which_beats_the_defaults(tmp_path: Path) -> None:
    file = _config_file(tmp_path, {"collect": {"seed": 5, "n_tomato_demos": 7}})
    config = collect.collect_config(_args(collect, ["--config", file, "--seed", "3"]))
    assert (config.seed, config.n_tomato_demos, config.n_cucumber_demos) == (3, 7, CollectConfig().n_cucumber_demos)
    config = collect.collect_config(_args(collect, ["--config", file, "--set", "collect.n_tomato_demos=9"]))
    assert (config.seed, config.n_tomato_demos) == (5, 9)
    with pytest.raises(ConfigError, match="collect.seed given both by --set and by its named flag"):
        collect.collect_config(_args(collect, ["--seed", "3", "--set", "collect.seed=4"]))
    # One named flag may set two fields; a nested field by dots.
    argv = ["--data", "d", "--out", "o", "--seed", "2", "--set", "embedding.model.crop_size=96"]
    configs = train_embedding.train_configs(_args(train_embedding, argv))
    assert configs["detector"].seed == configs["embedding"].seed == 2 and configs["embedding"].model.crop_size == 96


def test_run_takes_the_same_grammar(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    file = _config_file(tmp_path, {"run": {"seeds": 4, "budgets": [100, 300]}, "naive": {"ratio": 0.5}})
    config = run.resolve_run_config(_args(run, ["--preset", "quick", "--config", file, "--seeds", "3"]))
    assert (config.seeds, config.budgets, config.eval_episodes) == (3, (100, 300), QUICK.eval_episodes)
    assert config.overrides["naive"] == {"ratio": 0.5} and config.overrides["ppo"] == QUICK.overrides["ppo"]
    config = run.resolve_run_config(_args(run, ["--set", "run.seeds=2", "--set", "sac.policy_kwargs.net_arch=[64,64]"]))
    assert config.seeds == 2 and config.overrides == {"sac": {"policy_kwargs": {"net_arch": [64, 64]}}}
    with pytest.raises(ConfigError, match="RunConfig.seeds takes an integer"):
        run.resolve_run_config(_args(run, ["--set", 'run.seeds="2"']))
    out = str(tmp_path / "out")
    assert main(["run", "--agents", "naive", "--set", "naive.ratio=[1", "--out", out, "--dry-run"]) == 2
    assert "--set naive.ratio=[1: VALUE is not JSON" in capsys.readouterr().err


def test_settings_prints_every_field_with_its_value_and_docstring(capsys: pytest.CaptureFixture[str]) -> None:
    args = ["train-forward", "--data", "D", "--checkpoint", "C", "--set", "forward.model.hidden=96", "--epochs", "7"]
    with pytest.raises(SystemExit) as stop:
        main([*args, "--settings"])
    assert stop.value.code == 0
    out = capsys.readouterr().out
    assert "forward.epochs = 7\n    Passes over the training demonstrations." in out
    assert "forward.model.hidden = 96\n" in out
    assert "forward.teacher_forcing_fraction = " in out
    printed = [line.split(" = ")[0] for line in out.splitlines() if not line.startswith("    ")]
    assert printed == [f"forward.{name}" for name in field_names(ForwardTrainConfig())]


def test_integer_flags_name_their_range() -> None:
    parse = int_in(16, 512)
    assert parse("64") == 64
    for text, message in (("8", r"must be in \[16, 512\], got 8"), ("x", "expected an integer, got 'x'")):
        with pytest.raises(argparse.ArgumentTypeError, match=message):
            parse(text)
    with pytest.raises(argparse.ArgumentTypeError, match="must be >= 1, got 0"):
        int_in(1)("0")
