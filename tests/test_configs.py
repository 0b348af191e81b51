"""Config dataclasses from dicts (``agents.configs.from_dict``): round trips, and unknown fields refused by name."""

from __future__ import annotations

import dataclasses
import json

import pytest

from agents.configs import ConfigError, apply_overrides, from_dict
from agents.data import CollectConfig
from agents.detection import DetectorConfig
from agents.embedding import EmbeddingConfig
from agents.forward_model import ForwardConfig
from agents.length import LengthConfig
from agents.pipeline import PipelineConfig
from agents.planner import PlannerConfig
from agents.planner.loop import LoopConfig
from agents.training import DetectorTrainConfig, EmbeddingTrainConfig
from agents.training.forward import ForwardTrainConfig
from agents.training.length import LengthTrainConfig

CONFIGS = (
    DetectorTrainConfig,
    EmbeddingTrainConfig,
    LengthTrainConfig,
    ForwardTrainConfig,
    DetectorConfig,
    EmbeddingConfig,
    LengthConfig,
    ForwardConfig,
    CollectConfig,
    LoopConfig,
    PlannerConfig,
    PipelineConfig,
)
TRAINING = (DetectorTrainConfig, EmbeddingTrainConfig, LengthTrainConfig, ForwardTrainConfig)


@pytest.mark.parametrize("cls", CONFIGS, ids=lambda cls: cls.__name__)
def test_from_dict_inverts_to_dict_and_refuses_an_unknown_field_by_name(cls: type) -> None:
    config = cls()
    stored = json.loads(json.dumps(config.to_dict()))  # through JSON: tuples come back as lists
    assert cls.from_dict(stored) == config
    assert cls.from_dict({}) == config  # missing fields keep their defaults
    known = [f.name for f in dataclasses.fields(cls)]
    with pytest.raises(
        ConfigError, match=rf"^{cls.__name__} has no field 'no_such_field'; fields: {', '.join(known)}$"
    ):
        cls.from_dict({**stored, "no_such_field": 1})
    with pytest.raises(ConfigError, match=rf"{cls.__name__} has no fields 'typo_a', 'typo_b'; fields: {known[0]}, "):
        cls.from_dict({"typo_a": 1, "typo_b": 2})


@pytest.mark.parametrize("cls", TRAINING, ids=lambda cls: cls.__name__)
def test_a_nested_model_config_refuses_an_unknown_field_too(cls: type) -> None:
    model_cls = type(cls().model)
    first = dataclasses.fields(model_cls)[0].name
    expected = rf"{model_cls.__name__} has no field 'no_such_field' \(in 'model'\); fields: {first}, "
    with pytest.raises(ConfigError, match=expected):
        cls.from_dict({"model": {"no_such_field": 1}})
    with pytest.raises(ConfigError, match=expected):
        cls(model={"no_such_field": 1})  # a mapping given to the constructor is rebuilt the same way
    assert cls.from_dict({"model": {first: getattr(cls().model, first)}}) == cls()
    # Deeper: the path names where the field was.
    with pytest.raises(ConfigError, match=r"has no field 'no_such_field' \(in 'forward\.model'\)"):
        PipelineConfig.from_dict({"forward": {"model": {"no_such_field": 1}}})


def test_a_refused_value_is_a_config_error_naming_the_config() -> None:
    with pytest.raises(ConfigError, match=r"^PlannerConfig: elites must be in"):
        PlannerConfig.from_dict({"candidates": 4})
    with pytest.raises(ConfigError, match=r"^LoopConfig: loop\.round_growth must be"):
        LoopConfig.from_dict({"round_growth": 0.5})
    with pytest.raises(ConfigError, match=r"^EmbeddingConfig \(in 'model'\): "):
        EmbeddingTrainConfig.from_dict({"model": {"embedding_dim": 0}})
    with pytest.raises(ConfigError, match=r"CollectConfig: a config is a mapping of its fields, got \[1\]"):
        from_dict(CollectConfig, [1])  # type: ignore[arg-type]


def test_old_field_names_say_what_became_of_them() -> None:
    renamed = "has no field 'teacher_forcing_epochs' any more.*: it is called 'teacher_forcing_fraction' now"
    removed = "has no field 'cuttable_loss_weight' any more.*: phi no longer reads the cuttable length off z°"
    for old, message in (({"teacher_forcing_epochs": 0.5}, renamed), ({"cuttable_loss_weight": 1.0}, removed)):
        with pytest.raises(ConfigError, match=f"^ForwardTrainConfig {message}"):
            ForwardTrainConfig.from_dict(old)
        with pytest.raises(ConfigError, match=f"^ForwardTrainConfig {message}"):
            ForwardTrainConfig.from_dict({**old, "no_such_field": 1})  # the old name's message first
        with pytest.raises(ConfigError, match=message):
            apply_overrides(ForwardTrainConfig(), old)
    assert ForwardTrainConfig.from_dict({"teacher_forcing_fraction": 0.5}).teacher_forcing_fraction == 0.5
