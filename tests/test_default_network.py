"""AGDQNPolicy's default network (issue 16's winner), the paper switch, and checkpoints saved before the default."""

import io
import json
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from helpers import make_image_env

from sb3_agdqn import AGDQN, AGDQNPolicy
from sb3_agdqn.agdqn.policies import DEFAULT_REMEDIES
from sb3_agdqn.experiments.runs import RunSpecMismatch, check_spec, write_json
from sb3_agdqn.experiments.studies import build_specs
from sb3_agdqn.nets.agdqn.emission import EmissionNetwork
from sb3_agdqn.nets.agdqn.saliency import SaliencyEmission

SMALL = dict(n_glimpses=4, glimpse_size=8, lstm_hidden_size=16)


def make_policy(size: int = 36, **kwargs: object) -> AGDQNPolicy:
    th.manual_seed(0)
    return AGDQNPolicy(spaces.Box(0, 255, (3, size, size), np.uint8), spaces.Discrete(3), lambda _: 1e-3,
                       **{**SMALL, **kwargs})  # type: ignore[arg-type]


def test_the_default_is_saliency_placement_from_the_centred_layout() -> None:
    policy = make_policy()
    assert DEFAULT_REMEDIES == ("saliency", "centre") and policy.remedies == list(DEFAULT_REMEDIES)
    encoder = policy.q_net.encoder
    assert isinstance(encoder.emission, SaliencyEmission)  # type: ignore[union-attr]
    # "centre": one glimpse of the initial layout sits on the image centre.
    assert th.linalg.norm(encoder.init_locations, dim=-1).min() == 0  # type: ignore[union-attr]


@pytest.mark.parametrize("kwargs", [dict(paper=True), dict(remedies=())], ids=["paper", "no_remedies"])
def test_paper_true_is_the_papers_network(kwargs: dict) -> None:
    policy = make_policy(**kwargs)
    assert policy.remedies == [] and isinstance(policy.q_net.encoder.emission, EmissionNetwork)  # type: ignore[union-attr]
    reference = make_policy(remedies=())
    assert [p.shape for p in policy.parameters()] == [p.shape for p in reference.parameters()]


def test_without_emission_the_default_keeps_the_centred_layout() -> None:
    without_saliency = [name for name in DEFAULT_REMEDIES if name != "saliency"]
    assert make_policy(glimpse_kwargs=dict(use_emission=False)).remedies == without_saliency == ["centre"]
    assert make_policy(glimpse_kwargs=dict(use_emission=False), paper=True).remedies == []


def test_the_default_builds_on_images_smaller_than_its_saliency_maps() -> None:
    policy = make_policy(size=12, n_glimpses=2, glimpse_size=4)
    assert policy.q_net.encoder.emission.map_size == 12  # type: ignore[union-attr]


@pytest.mark.parametrize(
    "kwargs, match",
    [(dict(paper=True, remedies=["where"]), "`paper=True`.*takes no `remedies`"),
     (dict(paper=True, emission_lr_multiplier=2.0), "`paper=True`.*takes no `emission_lr_multiplier`"),
     (dict(paper="yes"), "`paper` must be True or False"),
     (dict(remedies=["salience"]), "salience")],
)
def test_bad_paper_switches_are_named(kwargs: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        make_policy(**kwargs)


def test_a_new_model_names_its_remedies_in_the_zip(tmp_path: Path) -> None:
    model = AGDQN("AGDQNPolicy", make_image_env(), policy_kwargs=SMALL, learning_starts=10, seed=0)
    assert model.policy_kwargs["remedies"] == list(DEFAULT_REMEDIES)
    model.save(tmp_path / "model.zip")
    with zipfile.ZipFile(tmp_path / "model.zip") as archive:
        assert '"remedies"' in archive.read("data").decode()
    assert AGDQN.load(tmp_path / "model.zip").policy.remedies == list(DEFAULT_REMEDIES)
    paper = AGDQN("AGDQNPolicy", make_image_env(), policy_kwargs=dict(SMALL, paper=True), seed=0)
    assert paper.policy_kwargs["remedies"] == []


def test_load_takes_the_training_policy_kwargs_without_remedies(tmp_path: Path) -> None:
    """The kwargs a model was built with load it, although its zip names the remedies they resolved to."""
    model = AGDQN("AGDQNPolicy", make_image_env(), policy_kwargs=SMALL, learning_starts=10, seed=0)
    model.save(tmp_path / "model.zip")
    assert AGDQN.load(tmp_path / "model.zip", policy_kwargs=SMALL).policy.remedies == list(DEFAULT_REMEDIES)
    with open(tmp_path / "model.zip", "rb") as stream:  # a file object is read again for the second try
        assert AGDQN.load(stream, policy_kwargs=SMALL).policy.remedies == list(DEFAULT_REMEDIES)
    # Kwargs naming another network are still refused, with SB3's message.
    with pytest.raises(ValueError, match="policy kwargs do not equal"):
        AGDQN.load(tmp_path / "model.zip", policy_kwargs=dict(SMALL, paper=True))
    with pytest.raises(ValueError, match="policy kwargs do not equal"):
        AGDQN.load(tmp_path / "model.zip", policy_kwargs=dict(SMALL, n_glimpses=2))


def _strip_remedies_from_zip(source: Path, target: Path) -> None:
    """The zip as the code before the default wrote it: policy_kwargs without ``remedies``."""
    with zipfile.ZipFile(source) as old, zipfile.ZipFile(target, "w") as new:
        for item in old.infolist():
            content = old.read(item.filename)
            if item.filename == "data":
                data = json.loads(content)
                kwargs = data["policy_kwargs"]
                assert kwargs.pop("remedies") == []
                content = json.dumps(data).encode()
            new.writestr(item, content)


def test_a_zip_saved_before_the_default_loads_the_papers_network(tmp_path: Path) -> None:
    env = make_image_env()
    model = AGDQN("AGDQNPolicy", env, policy_kwargs=dict(SMALL, remedies=[]), learning_starts=10, seed=0)
    model.save(tmp_path / "new.zip")
    _strip_remedies_from_zip(tmp_path / "new.zip", tmp_path / "old.zip")
    loaded = AGDQN.load(tmp_path / "old.zip", env=env)
    assert loaded.policy.remedies == [] and isinstance(loaded.policy.q_net.encoder.emission, EmissionNetwork)
    for a, b in zip(model.policy.state_dict().values(), loaded.policy.state_dict().values(), strict=True):
        th.testing.assert_close(a, b)


def test_a_policy_saved_before_the_default_loads_the_papers_network(tmp_path: Path) -> None:
    policy = make_policy(remedies=())
    policy.save(str(tmp_path / "policy.pt"))
    saved = th.load(tmp_path / "policy.pt", weights_only=False)
    assert saved["data"].pop("remedies") == []  # what a policy saved before issue 16 holds
    buffer = io.BytesIO()
    th.save(saved, buffer)
    buffer.seek(0)
    loaded = AGDQNPolicy.load(buffer)
    assert loaded.remedies == []
    for a, b in zip(policy.state_dict().values(), loaded.state_dict().values(), strict=True):
        th.testing.assert_close(a, b)
    make_policy().save(str(tmp_path / "default.pt"))  # a policy saved now names its remedies
    assert AGDQNPolicy.load(str(tmp_path / "default.pt")).remedies == list(DEFAULT_REMEDIES)


def test_a_run_folder_of_the_papers_default_is_not_taken_for_the_new_default(tmp_path: Path) -> None:
    spec = build_specs("comparison", algos=["agdqn"], seeds=[0], steps=100)[0]
    assert spec.hyperparams["policy_kwargs"]["remedies"] == list(DEFAULT_REMEDIES)
    old = spec.to_json()
    del old["hyperparams"]["policy_kwargs"]["remedies"]  # a spec.json written when the default was the paper's
    write_json(tmp_path / "spec.json", old)
    with pytest.raises(RunSpecMismatch, match="remedies"):
        check_spec(tmp_path, spec)
    # The same old folder is the remedies study's paper entry, which names no remedy.
    paper = build_specs("remedies", algos=["agdqn"], seeds=[0], steps=100)[0]
    old = paper.to_json()
    assert old["hyperparams"]["policy_kwargs"].pop("remedies") == []
    write_json(tmp_path / "spec.json", old)
    check_spec(tmp_path, paper)
