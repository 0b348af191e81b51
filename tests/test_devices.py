"""Tests of the device setting (agents.devices): resolving it, its errors, and where it is recorded."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest
import torch

from agents.checkpoints import BEST_NAME, LAST_NAME, read_checkpoint
from agents.data import CollectConfig, collect_dataset, load_dataset
from agents.detection import DetectorConfig
from agents.devices import DeviceError, check_device_setting, device_record, resolve_device
from agents.references import RandomPolicy, ReferenceAgent
from agents.training import DetectorTrainConfig, train_detector
from benchmarks.cli import main
from benchmarks.harness.spec import BenchmarkConfigError, JobSpec, RunConfig
from benchmarks.harness.worker import run_job

TINY = CollectConfig(n_cucumber_demos=3, n_tomato_demos=2, image_size=64, seed=1, split_fractions=(0.6, 0.2, 0.2))
SMALL_NET = DetectorConfig(channels=(8, 12, 16, 24, 32), convs_per_level=(1, 1, 1, 1, 1))


@pytest.fixture
def no_cuda(monkeypatch: pytest.MonkeyPatch) -> None:
    """This machine as one without CUDA, whatever it has."""
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)


# ---------------------------------------------------------------------------------------- resolving
@pytest.mark.parametrize("setting", ["cpu", "CPU", " cpu ", "auto", torch.device("cpu")])
def test_good_settings_resolve_to_the_cpu_without_cuda(setting: Any, no_cuda: None) -> None:
    assert resolve_device(setting) == torch.device("cpu")


def test_auto_and_cuda_resolve_to_a_cuda_device_where_there_is_one(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 2)
    monkeypatch.setattr(torch.cuda, "current_device", lambda: 0)
    assert resolve_device("auto") == resolve_device("cuda") == torch.device("cuda", 0)
    assert resolve_device("cuda:1") == torch.device("cuda", 1)
    with pytest.raises(DeviceError, match=r"'cuda:2'.*2 CUDA device\(s\) \(cuda:0 to cuda:1\)"):
        resolve_device("cuda:2")


@pytest.mark.parametrize("setting", ["tpu", "cuda:x", "cuda:", "gpu", "", "cuda:-1", "mps"])
def test_malformed_settings_are_named_with_the_forms_a_setting_takes(setting: str) -> None:
    with pytest.raises(DeviceError, match=r"expected one of 'auto', 'cpu', 'cuda', 'cuda:N'") as err:
        check_device_setting(setting)
    assert repr(setting) in str(err.value)
    with pytest.raises(DeviceError, match="expected one of"):
        resolve_device(setting)


@pytest.mark.parametrize("setting", ["cuda", "cuda:0", "cuda:3"])
def test_cuda_without_cuda_says_so_and_what_to_set_instead(setting: str, no_cuda: None) -> None:
    with pytest.raises(DeviceError) as err:
        resolve_device(setting)
    message = str(err.value)
    assert f"device {setting!r}: CUDA is not available on this machine" in message
    assert f"torch {torch.__version__}" in message
    assert "use the device 'cpu', or 'auto'" in message
    assert check_device_setting(setting) == setting  # the form itself is fine: a Ray worker may have CUDA


def test_device_record() -> None:
    assert device_record("cpu") == device_record(torch.device("cpu")) == {"device": "cpu"}


# ------------------------------------------------------------------------------ training and checkpoints
@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    torch.set_num_threads(1)
    return load_dataset(collect_dataset(tmp_path_factory.mktemp("dev") / "ds", TINY, progress=False))


def test_training_on_the_cpu_is_bitwise_the_default_and_records_the_device(dataset, tmp_path: Path) -> None:
    config = DetectorTrainConfig(epochs=2, batch_size=8, seed=0, model=SMALL_NET)
    default = train_detector(dataset, tmp_path / "default", config, progress=False)
    on_cpu = train_detector(dataset, tmp_path / "cpu", config, progress=False, device=resolve_device("cpu"))
    assert default.best_metrics == on_cpu.best_metrics and default.best_epoch == on_cpu.best_epoch
    for name in (BEST_NAME, LAST_NAME):
        a = read_checkpoint(tmp_path / "default" / "detector" / name, "detector")
        b = read_checkpoint(tmp_path / "cpu" / "detector" / name, "detector")
        assert a["model_state"].keys() == b["model_state"].keys()
        assert all(torch.equal(a["model_state"][k], b["model_state"][k]) for k in a["model_state"])
        assert a["device"] == b["device"] == {"device": "cpu"}
        assert all(t.device.type == "cpu" for t in b["model_state"].values())
    last = read_checkpoint(tmp_path / "cpu" / "detector" / LAST_NAME, "detector")
    assert "torch_cuda" not in last["rng_state"]  # a CPU run's resume state is as it was


def test_the_training_commands_refuse_a_bad_device_before_reading_anything(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], no_cuda: None
) -> None:
    missing = str(tmp_path / "no_dataset")
    for command in (
        ["train-embedding", "--data", missing, "--out", str(tmp_path / "ckpt")],
        ["train-forward", "--data", missing, "--checkpoint", str(tmp_path / "ckpt")],
    ):
        assert main([*command, "--device", "tpu"]) == 2
        err = capsys.readouterr().err
        assert f"slice-bench {command[0]}: --device: device 'tpu': expected one of" in err
        assert main([*command, "--device", "cuda"]) == 2
        assert "--device: device 'cuda': CUDA is not available on this machine" in capsys.readouterr().err


# --------------------------------------------------------------------------------------- benchmark jobs
class _DeviceAgent(ReferenceAgent):
    """The random policy with a ``train`` that takes the job's device (and keeps it)."""

    def __init__(self) -> None:
        super().__init__("random", RandomPolicy())
        self.device: Any = None

    def train(self, make_env: Any, budget_env_steps: int, seed: int, device: Any = None) -> Any:
        self.device = device
        return super().train(make_env, budget_env_steps, seed)


def _spec(device: str) -> JobSpec:
    return JobSpec("random", "SliceVegetable-v0", 0, 0, 1, {"image_size": 16, "arm_visual": "primitive"}, device=device)


def test_a_job_records_its_device_in_its_provenance(no_cuda: None) -> None:
    agent = _DeviceAgent()
    record = run_job(_spec("auto"), build=lambda: agent, threads=False)
    assert record["status"] == "ok", record.get("error")
    assert agent.device == torch.device("cpu")
    assert record["provenance"]["device"] == {"setting": "auto", "device": "cpu", "passed_to_agent": True}
    assert record["spec"]["device"] == "auto"
    # The device is no part of what the job is.
    assert _spec("auto").fingerprint() == _spec("cpu").fingerprint() == JobSpec.from_dict(record["spec"]).fingerprint()
    # A registered reference (its train takes no device) runs where it chooses, and says so.
    plain = run_job(_spec("cpu"), threads=False)
    assert plain["status"] == "ok" and plain["provenance"]["device"]["passed_to_agent"] is False
    # CUDA asked for where there is none: the job fails, and its message says why.
    failed = run_job(_spec("cuda"), build=lambda: _DeviceAgent(), threads=False)
    assert failed["status"] == "failed"
    assert "failed in resolving the device" in failed["error"]["message"]
    assert "CUDA is not available on this machine" in failed["error"]["message"]


def test_a_run_refuses_a_bad_device_before_any_job(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], no_cuda: None
) -> None:
    with pytest.raises(BenchmarkConfigError, match="device 'tpu': expected one of"):
        RunConfig(device="tpu")
    assert RunConfig(device=" CUDA:1 ").device == "cuda:1"
    assert json.loads(json.dumps(RunConfig().to_dict()))["device"] == "auto"
    out = tmp_path / "run"
    for flags in (["--device", "cuda"], ["--set", "run.device=cuda"]):
        assert main(["run", "--agents", "random", "--seeds", "1", "--out", str(out), *flags]) == 2
        assert "device 'cuda': CUDA is not available on this machine" in capsys.readouterr().err
    assert main(["run", "--agents", "random", "--seeds", "1", "--out", str(out), "--set", "run.device=cuda:x"]) == 2
    assert "device 'cuda:x': expected one of" in capsys.readouterr().err
    assert not (out / "jobs").exists()


def test_an_sb3_agent_takes_no_device_among_its_hyperparameters() -> None:
    from agents.sb3 import HyperparameterError, load_hyperparams

    with pytest.raises(HyperparameterError, match="sac: device is not a hyperparameter.*run's device setting"):
        load_hyperparams("sac", "SliceVegetable-v0", {"device": "cuda"})
