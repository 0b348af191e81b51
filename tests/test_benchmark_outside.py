"""Outside agents: ``module:attribute`` and ``slice_bench.agents`` entry points, their origin in the records
and the fingerprint (the registered agents' fingerprints unchanged), each kind of bad input failing its own
jobs with a message naming the agent, and scoring a policy's bad input and bad arguments."""

from __future__ import annotations

import json
import textwrap
from pathlib import Path

import numpy as np
import pytest

from agents.registry import AgentLoadError, get_spec, installed_agents, make_agent
from benchmarks.cli import main
from benchmarks.harness import score_policy
from benchmarks.harness.presets import STANDARD
from benchmarks.harness.runner import run_benchmark
from benchmarks.harness.spec import BenchmarkConfigError, JobSpec, RunConfig, expand_jobs
from benchmarks.report import leaderboard
from benchmarks.report.publish import publish_run

ROOT = Path(__file__).resolve().parents[1]
TINY = {"seeds": 1, "eval_episodes": 2, "image_size": 16, "arm_visual": "primitive", "bootstrap_reps": 50}

AGENTS = '''
import numpy as np
from agents.registry import AgentSpec, TrainReport


class Constant:
    """Commands 1 cm; what it does wrong is set by ``broken``."""

    def __init__(self, broken=None):
        self.broken = broken

    def hyperparameters(self):
        return {"command_mm": 10.0}

    def train(self, make_env, budget_env_steps, seed):
        if self.broken == "train":
            raise RuntimeError("boom in train")
        return TrainReport(env_steps=0, wall_time_s=0.0)

    def wrap_eval_env(self, env):
        return env

    def reset(self, seed):
        pass

    def act(self, obs):
        if self.broken == "act":
            raise RuntimeError("boom in act")
        if self.broken == "shape":
            return np.array([0.01, 0.01], np.float32)
        if self.broken == "nan":
            return np.array([np.nan], np.float32)
        return np.array([0.01], np.float32)

    def close(self):
        pass


def make_agent(env_id, overrides):
    return Constant()


def train_raises(env_id):
    return Constant("train")


def act_raises():
    return Constant("act")


def wrong_shape(env_id, overrides):
    return Constant("shape")


def nan_action(env_id, overrides):
    return Constant("nan")


def not_an_agent(env_id, overrides):
    return object()


SPEC = AgentSpec(
    name="scripted_cm", factory="sbtest_agents:make_agent", description="1 cm always", kind="reference", trains=False
)
NOT_A_FACTORY = 3
'''


@pytest.fixture
def agents_module(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """``sbtest_agents`` (a module of factories, good and bad) and an installed distribution ``sbtest-dist``
    1.2.3 that declares two of them in the ``slice_bench.agents`` entry-point group, on the import path."""
    (tmp_path / "sbtest_agents.py").write_text(textwrap.dedent(AGENTS), encoding="utf-8")
    dist = tmp_path / "sbtest_dist-1.2.3.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: sbtest-dist\nVersion: 1.2.3\n", encoding="utf-8")
    (dist / "entry_points.txt").write_text(
        "[slice_bench.agents]\nsbtest_constant = sbtest_agents:make_agent\nsbtest_scripted = sbtest_agents:SPEC\n",
        encoding="utf-8",
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.chdir(tmp_path)
    return tmp_path


def test_registered_agents_keep_their_fingerprints_and_records() -> None:
    # The committed standard records' fingerprints are what this checkout computes for those jobs.
    config = RunConfig(**{**STANDARD.to_dict(), "agents": ("random", "ppo"), "seeds": 1, "extra_budgets": ()})
    for job in expand_jobs(config):
        path = ROOT / "results" / "standard" / "jobs" / f"{job.job_id}.json"
        record = json.loads(path.read_text())
        assert job.fingerprint() == record["fingerprint"], job.job_id
        assert "agent_origin" not in job.to_dict() and "agent_origin" not in record["spec"]
        assert JobSpec.from_dict(record["spec"]).agent_origin is None


def test_outside_agents_by_module_attribute_and_entry_point(
    agents_module: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert {"sbtest_constant", "sbtest_scripted"} <= set(installed_agents())
    by_module = get_spec("sbtest_agents:make_agent")
    assert by_module.name == "sbtest_agents" and by_module.kind == "model-free" and by_module.trains
    assert get_spec("mine=sbtest_agents:make_agent").name == "mine"
    installed = get_spec("sbtest_constant")
    assert installed.origin["entry_point"] == "sbtest_constant"
    assert (installed.origin["distribution"], installed.origin["version"]) == ("sbtest-dist", "1.2.3")
    scripted = get_spec("sbtest_scripted")  # an AgentSpec: its kind, trains, description
    assert (scripted.name, scripted.kind, scripted.trains) == ("sbtest_scripted", "reference", False)
    assert main(["run", "--list-agents"]) == 0
    listed = capsys.readouterr().out
    assert "sbtest_constant" in listed and "sbtest_agents:make_agent, from sbtest-dist 1.2.3" in listed
    # A run of each kind, at two budgets: the records and the entries name the factory and the version.
    agents = ("sbtest_constant", "sbtest_scripted", "mine=sbtest_agents:make_agent")
    config = RunConfig(agents=agents, budgets=(24, 48), executor="inline", out="out", **TINY)
    outcome = run_benchmark(config)
    assert not outcome.failed and sorted(outcome.ran) == [
        "mine__SliceVegetable-v0__b24__s0",
        "mine__SliceVegetable-v0__b48__s0",
        "sbtest_constant__SliceVegetable-v0__b24__s0",
        "sbtest_constant__SliceVegetable-v0__b48__s0",
        "sbtest_scripted__SliceVegetable-v0__b0__s0",  # nothing to train: budget 0
    ]
    record = json.loads((agents_module / "out/jobs/sbtest_constant__SliceVegetable-v0__b24__s0.json").read_text())
    assert record["spec"]["agent_origin"]["version"] == "1.2.3"
    assert record["spec"]["agent_origin"]["factory"] == "sbtest_agents:make_agent"
    board = leaderboard.load(publish_run(config).leaderboard_path)
    entries = {e["agent"]: e for e in board["entries"]}
    assert entries["sbtest_constant"]["agent_origin"]["version"] == "1.2.3"
    assert entries["sbtest_scripted"]["agent_kind"] == "reference"
    assert entries["sbtest_scripted"]["agent_description"] == "1 cm always"
    # The fingerprint covers the origin: another version of the package is another experiment.
    job = JobSpec.from_dict(record["spec"])
    other = JobSpec.from_dict({**record["spec"], "agent_origin": {**job.agent_origin, "version": "1.2.4"}})
    assert other.fingerprint() != job.fingerprint() == record["fingerprint"]
    # A registered agent's name cannot be taken, and an entry that is neither is an unknown agent.
    with pytest.raises(ValueError, match="name of a registered agent"):
        get_spec("ppo=sbtest_agents:make_agent")
    assert main(["run", "--agents", "ppo=sbtest_agents:make_agent", "--seeds", "1", "--out", "x"]) == 2
    assert "'ppo' is the name of a registered agent; name yours" in capsys.readouterr().err
    with pytest.raises(AgentLoadError, match="neither a factory"):
        get_spec("sbtest_agents:NOT_A_FACTORY")


BAD = {
    "noimport": ("noimport=sbtest_nosuch_module:make", "cannot import module 'sbtest_nosuch_module'"),
    "noattr": ("noattr=sbtest_agents:no_such_factory", "has no attribute 'no_such_factory'"),
    "notagent": (
        "notagent=sbtest_agents:not_an_agent",
        "returned an object of type object, not a BenchmarkAgent: it has no hyperparameters",
    ),
    "trainraises": ("trainraises=sbtest_agents:train_raises", "failed in train(): boom in train"),
    "actraises": (
        "actraises=sbtest_agents:act_raises",
        "failed in the evaluation: boom in act (raised by act() at episode seed",
    ),
    "shape": (
        "shape=sbtest_agents:wrong_shape",
        "act() returned an action of shape (2,); the evaluation env's action space",
    ),
    "nan": ("nan=sbtest_agents:nan_action", "act() returned a non-finite action [nan] (at episode seed"),
}


def test_each_bad_outside_agent_fails_its_own_jobs_only(
    agents_module: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    args = ["run", "--agents", "random", *(ref for ref, _ in BAD.values()), "--budgets", "24", "--seeds", "1"]
    args += ["--eval-episodes", "2", "--image-size", "16", "--arm-visual", "primitive", "--executor", "inline"]
    args += ["--bootstrap-reps", "50", "--progress", "off", "--out", "out"]
    assert main(args) == 1  # some jobs failed; the run went on
    printed = capsys.readouterr().out
    assert "[1/8]" in printed and "agent 'noimport' cannot run" in printed
    jobs = agents_module / "out" / "jobs"
    assert json.loads((jobs / "random__SliceVegetable-v0__b0__s0.json").read_text())["status"] == "ok"
    for name, (_, expected) in BAD.items():
        record = json.loads((jobs / f"{name}__SliceVegetable-v0__b24__s0.json").read_text())
        assert record["status"] == "failed" and "metrics" not in record and "episodes" not in record
        message = record["error"]["message"]
        assert message.startswith(f"agent '{name}'") and expected in message, message
        assert "Traceback" in record["error"]["traceback"]
    board = leaderboard.load(agents_module / "out" / "leaderboard.json")
    assert [e["agent"] for e in board["entries"]] == ["random"]  # nothing of theirs became a result
    assert sorted(f["job_id"].partition("__")[0] for f in board["failures"]) == sorted(BAD)


def test_bad_input_to_score_policy(agents_module: Path, capsys: pytest.CaptureFixture[str]) -> None:
    import sbtest_agents

    tiny = {"seeds": 1, "eval_episodes": 1, "report": False}
    with pytest.raises(BenchmarkConfigError, match="registered agent's name"):
        score_policy(lambda obs: np.array([0.01], np.float32), "ppo", 100, "scored", **tiny)
    with pytest.raises(BenchmarkConfigError, match="budget must be") as err:
        score_policy(lambda obs: np.array([0.01], np.float32), "mine", -1, "scored", **tiny)
    assert err.value.setting == "budget"
    with pytest.raises(TypeError, match="a callable observation -> action or a BenchmarkAgent"):
        score_policy(3, "mine", 100, "scored", **tiny)
    outcome = score_policy(lambda obs: np.array([np.nan], np.float32), "nan_policy", 100, "scored", **tiny)
    record = outcome.records[0]
    assert outcome.failed == [record["job_id"]] and "metrics" not in record
    assert (
        record["error"]["message"].startswith("agent 'nan_policy'")
        and "non-finite action" in record["error"]["message"]
    )
    trains = sbtest_agents.Constant()
    trains.train = lambda make_env, budget, seed: sbtest_agents.TrainReport(env_steps=5, wall_time_s=0.0)
    outcome = score_policy(trains, "trains", 100, "scored", **tiny)
    assert "a scored policy trains nothing" in outcome.records[0]["error"]["message"]
    # The command line: a factory that does not import, or that makes no policy, is refused up front.
    for policy, expected in (
        ("sbtest_nosuch_module:make", "cannot import 'sbtest_nosuch_module'"),
        ("sbtest_agents:NOT_A_FACTORY", "is a int: name a factory"),
        ("sbtest_agents:not_an_agent", "missing 2 required positional arguments"),
    ):
        assert main(["score", "--policy", policy, "--name", "mine", "--budget", "1", "--out", "scored"]) == 2
        assert expected in capsys.readouterr().err


def test_make_agent_checks_what_a_factory_returns(agents_module: Path) -> None:
    with pytest.raises(TypeError, match=r"agent 'notagent'.*not a BenchmarkAgent: it has no hyperparameters, train"):
        make_agent("notagent=sbtest_agents:not_an_agent", "SliceVegetable-v0")
    with pytest.raises(TypeError, match="takes no overrides"):
        make_agent("sbtest_agents:act_raises", "SliceVegetable-v0", {"x": 1})
    assert make_agent("sbtest_agents:act_raises", "SliceVegetable-v0").broken == "act"  # takes no keyword at all
