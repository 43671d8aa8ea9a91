"""Every agent source in one experiment, end to end on Ray: an sb3-contrib QR-DQN zip, an
rl-zoo3 run folder (trained by rl-zoo3's CLI), a Hugging Face Hub model (from a local cache,
offline) and a CleanRL-style torch Q-network; and each source's bad input exits 2 naming the
entry and what is supported, with nothing written."""

from __future__ import annotations

import os
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

pytestmark = pytest.mark.integration

AGENTS = str(Path(__file__).resolve().parents[1] / "agents")
sys.path.insert(0, AGENTS)  # cleanrl_q (the torch factory) and zoo_files
# the torch factory must be importable where the jobs run, as a user's installed package
# would be: the Ray workers of the session (started after collection) inherit this PYTHONPATH
os.environ["PYTHONPATH"] = os.pathsep.join(p for p in (AGENTS, os.environ.get("PYTHONPATH")) if p)

import cleanrl_q  # noqa: E402
from zoo_files import hub_cache, train_zoo  # noqa: E402

ENV = "CartPole-v1"
HUB = f"sb3/qrdqn-{ENV}"  # served from the cache: an rl-zoo3 QR-DQN run


@pytest.fixture(scope="module")
def sources(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """A QR-DQN zip, an rl-zoo3 run, a Hub cache serving that run, torch weights, a PPO zip."""
    from sb3_contrib import QRDQN
    from stable_baselines3 import PPO

    root = tmp_path_factory.mktemp("sources")
    qrdqn = root / "qrdqn.zip"
    QRDQN("MlpPolicy", ENV, learning_starts=100, seed=0, device="cpu",
          policy_kwargs={"net_arch": [16], "n_quantiles": 10}).learn(300).save(qrdqn)  # fmt: skip
    ppo = root / "ppo.zip"
    PPO("MlpPolicy", ENV, n_steps=64, batch_size=32, seed=0, device="cpu").learn(64).save(ppo)
    zoo = train_zoo(root / "logs")
    hub_run = train_zoo(root / "logs", "qrdqn")
    cache = hub_cache(root / "hf", HUB, {
        f"qrdqn-{ENV}.zip": hub_run / f"{ENV}.zip", "config.yml": hub_run / ENV / "config.yml",
        "args.yml": hub_run / ENV / "args.yml",
    })  # fmt: skip
    weights = cleanrl_q.train(root / "q.pt", steps=1_000)
    return {"qrdqn": qrdqn, "ppo": ppo, "zoo": zoo, "hf": cache, "weights": weights}


@pytest.fixture
def offline_hub(sources: dict[str, Path], monkeypatch: pytest.MonkeyPatch) -> None:
    """huggingface_hub reading the test's cache only (its settings, read at import, patched)."""
    import huggingface_hub.constants as hub

    monkeypatch.setattr(hub, "HF_HUB_CACHE", str(sources["hf"]))
    monkeypatch.setattr(hub, "HF_HUB_OFFLINE", True)
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")


def _spec(models: list[dict[str, Any]], name: str = "sources") -> dict[str, Any]:
    return {
        "name": name,
        "env": ENV,
        "agents": {"models": models, "threshold": 0, "nominal_episodes": 2},
        "calibration": {
            "transitions": 300,
            "methods": [
                {"name": "cc-disc", "alpha": 0.1, "bins": 3, "min_calib": 10},
                {
                    "name": "cc-nn",
                    "k": 10,
                    "label": "cc-nn-embedding",
                    "options": {"features": "embedding"},
                },
            ],
        },  # fmt: skip
        "evaluation": {
            "episodes": 3,
            "r_min": 0.0,
            "shift": {"param": "length", "values": [0.5, 1.0]},
        },
        "report": {"reps": 200},
    }


def _models(sources: dict[str, Path]) -> list[dict[str, Any]]:
    return [
        {"path": str(sources["qrdqn"])},
        {"zoo": str(sources["zoo"])},
        {"hub": HUB, "seed": 7},
        {
            "torch": {
                "factory": "cleanrl_q:make_q",
                "weights": str(sources["weights"]),
                "gamma": 0.99,
            }
        },
    ]


def test_every_source_runs_in_one_experiment(
    ray_local: None, sources: dict[str, Path], offline_hub: None, tmp_path: Path
) -> None:
    import mlflow.pyfunc

    from service.planner.plan import plan
    from service.scheduler import Driver
    from service.spec.experiment import parse_spec
    from service.store.reads import ratios_frame
    from service.workspace import Workspace

    spec = parse_spec(_spec(_models(sources)))
    models = spec.imported_models()
    assert [m.algo for m in models] == ["qrdqn", "dqn", "qrdqn", "torch"]
    assert [m.seed for m in models] == [0, 1, 7, 3]
    assert len({m.sha256 for m in models}) == 4
    assert len([j for j in plan(spec) if j.kind == "train"]) == 4
    # ccalib plan prices it: four screenings, eight calibrations, twelve evaluations
    from typer.testing import CliRunner

    from service.cli.app import app

    path = tmp_path / "sources.yaml"
    path.write_text(yaml.safe_dump(_spec(_models(sources))))
    priced = CliRunner().invoke(app, ["plan", str(path), "--db", f"sqlite:///{tmp_path}/none.db"])
    assert priced.exit_code == 0, priced.output
    cells = [[c.strip() for c in line.split("│")] for line in priced.output.splitlines()]
    rows = {c[1]: c[3] for c in cells if len(c) > 3 and c[1] in ("train", "calibrate", "evaluate")}
    assert rows == {"train": "4", "calibrate": "8", "evaluate": "12"}, priced.output
    with Workspace.resolve(tmp_path / "ws") as ws:
        store = ws.store()
        summary = Driver(store, ws.artefacts(), ws.tracker()).run(spec)
        assert summary.ok, summary.failed
        ratios = ratios_frame(store, summary.experiment_id)
        assert set(ratios["algo"]) == {"qrdqn", "dqn", "torch"}
        assert set(ratios["method"]) == {"cc-disc", "cc-nn-embedding"}
        assert sorted(ratios["shift_value"].unique()) == [0.5, 1.0]
        assert np.isfinite(ratios["ratio"].dropna()).all() and len(ratios.dropna(subset=["ratio"]))
        # the torch agent's calibrated policy loads (its factory importable here) and acts
        tracker = ws.tracker()
        runs = tracker.client.search_runs(
            [tracker.experiment_id("sources")], "tags.`ccalib.kind` = 'calibrate'"
        )
        torch_runs = [r for r in runs if r.data.params.get("algo") == "torch"] or runs
        local = tracker.client.download_artifacts(
            torch_runs[0].info.run_id, "policy", str(tmp_path)
        )
        actions = mlflow.pyfunc.load_model(local).predict(np.zeros((3, 4), dtype=np.float32))
        assert actions.shape == (3,) and set(actions) <= {0, 1}


@pytest.mark.parametrize(
    ("case", "field", "words"),
    [
        ("ppo", "agents.models.0.path", "it is a PPO model"),
        ("hub-missing", "agents.models.0.hub", "not-cached.zip in the local cache (HF_HUB_OFFLINE is on)"),
        ("factory", "agents.models.0.torch", "factory 'no_such_pkg:make_q' does not import"),
        ("weights", "agents.models.0.torch", "does not fit the network of factory 'cleanrl_q:make_wide'"),
        ("zoo-env", "agents.models.0.zoo", "was trained in CartPole-v1"),
        ("two", "agents.models.0", "give exactly one of path, uri, zoo, hub, torch"),
        ("twice", "agents.models.1.zoo", "the same model as agents.models.0"),
        ("packed", "agents.models.0.path", "is a packed torch Q-network; give it as torch:"),
    ],
)  # fmt: skip
def test_a_bad_source_exits_2_and_writes_nothing(
    sources: dict[str, Path], offline_hub: None, tmp_path: Path, case: str, field: str, words: str
) -> None:
    from typer.testing import CliRunner

    from service.cli.app import app

    torch_entry = {"factory": "cleanrl_q:make_q", "weights": str(sources["weights"]), "gamma": 0.99}
    entry: dict[str, Any] = {
        "ppo": {"path": str(sources["ppo"])},
        "hub-missing": {"hub": "sb3/not-cached"},
        "factory": {"torch": {**torch_entry, "factory": "no_such_pkg:make_q"}},
        "weights": {"torch": {**torch_entry, "factory": "cleanrl_q:make_wide"}},
        "zoo-env": {"zoo": str(sources["zoo"])},
        "two": {"zoo": str(sources["zoo"]), "path": str(sources["qrdqn"])},
        "twice": {"path": str(sources["zoo"] / f"{ENV}.zip")},
        "packed": {"path": str(tmp_path / "packed.zip")},  # it would name code to import
    }[case]
    if case == "packed":
        import gymnasium as gym

        from ccalib.agents.torchnet import pack

        made = gym.make(ENV)
        blob = pack("cleanrl_q:make_q", sources["weights"].read_bytes(), 0.99,
                    made.observation_space, made.action_space)  # fmt: skip
        (tmp_path / "packed.zip").write_bytes(blob)
    spec = _spec([entry, {"zoo": str(sources["zoo"])}] if case == "twice" else [entry], "bad")
    if case == "zoo-env":  # the run trained on CartPole; this experiment is Acrobot's
        spec["env"] = "Acrobot-v1"
        spec["evaluation"]["shift"] = {"param": "link_mass_1", "values": [1.0]}
    path = tmp_path / "spec.yaml"
    path.write_text(yaml.safe_dump(spec))
    ws = tmp_path / "ws"
    result = CliRunner().invoke(app, ["run", str(path), "-w", str(ws), "--no-progress"])
    said = " ".join(result.output.split())
    assert result.exit_code == 2, result.output
    assert field in said and words in said, said
    assert not ws.exists()


def test_calibrate_takes_every_source_and_refuses_bad_ones(
    sources: dict[str, Path], offline_hub: None, tmp_path: Path
) -> None:
    import json

    from typer.testing import CliRunner

    from service.cli.app import app

    common = ["--transitions", "200"]
    ok = {
        "qrdqn": [str(sources["qrdqn"]), "--env", ENV],
        "zoo": [str(sources["zoo"])],  # its own env
        "hub": [f"hub:{HUB}"],
        "torch": [
            str(sources["weights"]),
            "--factory",
            "cleanrl_q:make_q",
            "--gamma",
            "0.99",
            "--env",
            ENV,
        ],  # fmt: skip
    }
    # a run trained with env keywords is calibrated in that env (args.yml's env_kwargs)
    import shutil

    keyed = tmp_path / "keyed-run"
    shutil.copytree(sources["zoo"], keyed)
    args_yml = keyed / ENV / "args.yml"
    text = args_yml.read_text().replace(
        "- - env_kwargs\n    - null", "- - env_kwargs\n    - {sutton_barto_reward: true}"
    )
    assert text != args_yml.read_text()
    args_yml.write_text(text)
    ok["zoo-kwargs"] = [str(keyed)]
    for name, args in ok.items():
        out = tmp_path / name
        result = CliRunner().invoke(app, ["calibrate", *args, *common, "--out", str(out)])
        assert result.exit_code == 0, (name, result.output)
        summary = json.loads((out / "summary.json").read_text())
        assert 0.0 <= summary["coverage"] <= 1.0
        kwargs = {"sutton_barto_reward": True} if name == "zoo-kwargs" else None
        assert summary.get("env_kwargs") == kwargs, (name, summary)
    bad = {
        "ppo": ([str(sources["ppo"]), "--env", ENV], "it is a PPO model"),
        "hub": (["hub:sb3/not-cached"], "in the local cache (HF_HUB_OFFLINE is on)"),
        "no-env": ([str(sources["qrdqn"])], "--env is required"),
        "gamma-alone": (
            [str(sources["weights"]), "--gamma", "0.9", "--env", ENV],
            "--factory and --gamma go together",
        ),  # fmt: skip
        "gamma-zero": (
            [
                str(sources["weights"]),
                "--factory",
                "cleanrl_q:make_q",
                "--gamma",
                "0",
                "--env",
                ENV,
            ],
            "greater than 0",
        ),  # fmt: skip
    }
    for name, (args, words) in bad.items():
        out = tmp_path / f"bad-{name}"
        result = CliRunner().invoke(app, ["calibrate", *args, *common, "--out", str(out)])
        said = " ".join(result.output.split())
        assert result.exit_code == 2 and words in said, (name, said)
        assert not out.exists()
