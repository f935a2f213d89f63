"""The solver queried mid-episode (uav_env.expert) and the imitation ceiling (experiments ceiling)."""

import json

import gymnasium as gym
import numpy as np
import pytest
import torch as th

import uav_env  # noqa: F401  (registers the ids)
from sb3_agdqn.experiments.__main__ import main
from sb3_agdqn.experiments.ceiling import CeilingError, CeilingSpec, Imitation, run_ceilings, summarize
from uav_env.expert import UNREACHABLE, Expert
from uav_env.geometry import FORWARD, LEFT, RIGHT


@pytest.mark.parametrize("kwargs", [dict(n_obstacles=10), dict(dynamic_obstacles=4)])
def test_expert_agrees_with_the_solver_and_flies_to_the_finish(kwargs):
    env = gym.make("UAVObstacleAvoidanceSmall-v0", image_size=16, **kwargs).unwrapped
    for k in range(20):
        env.reset(seed=k, options={"layout": k})
        solution = env.solve()
        expert = Expert(env.course, env.layout)
        flight = env._flight
        assert expert.action_costs(flight.position, 0).min() == solution.steps
        for _ in range(env.course.max_steps):
            _, _, terminated, _, info = env.step(expert.action(flight.position, flight.t))
            if terminated:
                break
        assert info["is_success"] and info["steps"] == solution.steps


def test_expert_recovers_from_a_detour_and_masks_every_optimal_action():
    env = gym.make("UAVObstacleAvoidanceSmall-v0", image_size=16, n_obstacles=0).unwrapped
    env.reset(seed=0, options={"layout": 0})
    expert = Expert(env.course, env.layout)
    flight = env._flight
    env.step(LEFT)  # off the optimal path: on an empty course only forward is optimal from anywhere
    costs = expert.action_costs(flight.position, flight.t)
    assert costs[FORWARD] == env.course.n_rows and costs[LEFT] == costs[RIGHT] == env.course.n_rows + 1
    assert expert.optimal_actions(flight.position, flight.t).tolist() == [False, False, True]
    assert (expert.action_costs(flight.position, expert.horizon) == UNREACHABLE).all()  # past the horizon
    with pytest.raises(ValueError, match="not a lattice node"):
        expert.node(np.array([0.5, 0.0, 1.5]))


def _spec(encoder, **kw):
    base = dict(env_overrides=dict(image_size=36), iterations=1, layouts_per_iteration=3, grad_steps=2,
                batch_size=2, eval_episodes=2)
    return CeilingSpec(encoder=encoder, **{**base, **kw})


def test_imitation_learns_the_empty_course():
    """On an empty course the solver always says forward: a learner that cannot learn that fails here."""
    spec = _spec("cnn", env_overrides=dict(image_size=36, n_obstacles=0), layouts_per_iteration=4, grad_steps=30,
                 learning_rate=1e-3,
                 eval_episodes=3)
    result = Imitation(spec).run()
    assert result["final_success_rate"] == 1.0
    assert result["curve"][-1]["loss"] < 0.2


def test_ceiling_runs_every_encoder_skips_finished_runs_and_writes_the_table(tmp_path):
    specs = [_spec(e) for e in ("agdqn", "darqn", "drqn", "cnn")]
    summary = run_ceilings(specs, tmp_path)
    assert list(summary["encoders"]) == ["agdqn", "darqn", "drqn", "cnn"]
    assert summary["env_kwargs"]["image_size"] == 36
    stamp = (tmp_path / "drqn" / "seed_0" / "result.json").stat().st_mtime_ns
    run_ceilings(specs[2:3], tmp_path)
    assert (tmp_path / "drqn" / "seed_0" / "result.json").stat().st_mtime_ns == stamp
    assert "| DRQN |" in (tmp_path / "results.md").read_text()
    result = json.loads((tmp_path / "cnn" / "seed_0" / "result.json").read_text())
    assert result["curve"][0]["beta"] == 1.0 and result["curve"][0]["labelled_states"] > 0
    # Where AG-DQN's glimpses looked on the final test: AG-DQN's rows only, in the table too.
    final = json.loads((tmp_path / "agdqn" / "seed_0" / "result.json").read_text())["curve"][-1]
    assert final["glimpse_spread_px"] >= 0 and 0 <= final["glimpse_centre_seen"] <= 1
    assert not any(key.startswith("glimpse_") for key in result["curve"][-1])
    assert summary["encoders"]["agdqn"]["glimpse_spread_px"] == final["glimpse_spread_px"]
    assert "glimpse_spread_px" not in summary["encoders"]["drqn"]
    table = (tmp_path / "results.md").read_text()
    assert "| glimpse spread (px) |" in table and f"| {final['glimpse_spread_px']:.1f} |" in table


@pytest.mark.parametrize(("kwargs", "message"), [
    (dict(encoder="resnet"), "unknown encoder 'resnet'"),
    (dict(encoder="drqn", iterations=0), "iterations must be an integer >= 1"),
    (dict(encoder="drqn", layouts_per_iteration=0), "layouts_per_iteration must be an integer >= 1"),
    (dict(encoder="drqn", beta=1.5), r"beta must be in \[0, 1\]"),
    (dict(encoder="agdqn", placement_target_coef=-1.0), "`placement_target_coef` must be a number >= 0"),
])
def test_bad_specs_are_named(kwargs, message):
    with pytest.raises(CeilingError, match=message):
        CeilingSpec(**kwargs)


@pytest.mark.parametrize(("argv", "message"), [
    (["ceiling", "--encoders", "resnet"], "unknown encoder 'resnet'"),
    (["ceiling", "--env-set", "fov"], "--env-set expects key:value"),
    (["ceiling-report", "--out", "MISSING"], "does not exist"),
    (["ceiling", "--encoders", "agdqn", "--placement-target-coef", "-1"], "`placement_target_coef` must be a number"),
])
def test_ceiling_cli_errors(argv, message, capsys, tmp_path):
    argv = [str(tmp_path / a) if a == "MISSING" else a for a in argv]
    assert main(argv) == 2
    assert message in capsys.readouterr().err


def test_ceiling_cli_refuses_a_zero_budget(capsys):
    with pytest.raises(SystemExit):
        main(["ceiling", "--iterations", "0"])
    assert "must be >= 1" in capsys.readouterr().err


def test_ceiling_report_without_runs_is_a_clear_error(tmp_path):
    with pytest.raises(CeilingError, match="no finished ceiling runs"):
        summarize(tmp_path)


def test_chase_camera_sees_more_than_the_eye_camera_and_bad_values_are_named():
    eye = gym.make("UAVObstacleAvoidanceSmall-v0", image_size=32)
    chase = gym.make("UAVObstacleAvoidanceSmall-v0", image_size=32, camera_height=1.2, camera_back=1.5,
                     camera_pitch=35)
    a, _ = eye.reset(seed=0, options={"layout": 0})
    b, _ = chase.reset(seed=0, options={"layout": 0})
    assert not np.array_equal(a, b)
    for key, value in (("camera_height", 2.0), ("camera_back", -1), ("camera_pitch", 90)):
        with pytest.raises(ValueError, match=key):
            gym.make("UAVObstacleAvoidanceSmall-v0", image_size=32, **{key: value})


def test_placement_noise_adds_its_reinforce_loss_to_the_imitation_and_leaves_nothing_behind(monkeypatch):
    from sb3_agdqn.experiments import ceiling

    calls = []

    def recording(log_probs, step_losses, baseline, mask):
        calls.append((tuple(log_probs.shape), bool(log_probs.requires_grad), float(step_losses.min())))
        assert baseline.shape == step_losses.shape and not baseline.requires_grad
        assert not th.equal(baseline, step_losses), "the baseline is the pass without noise"
        return ceiling_loss(log_probs, step_losses, baseline, mask)

    ceiling_loss = ceiling.placement_reinforce_loss
    monkeypatch.setattr(ceiling, "placement_reinforce_loss", recording)
    spec = _spec("agdqn", policy_overrides={"glimpse_kwargs": {"placement_noise": 0.2}})
    imitation = Imitation(spec)
    imitation.dataset = [imitation.fly(imitation.train_env, k, k, beta=1.0) for k in range(2)]
    assert np.isfinite(imitation.train(3))
    lengths = {len(e.frames) for e in imitation.dataset}  # a batch of 2 is as long as its longest episode
    assert len(calls) == 3
    assert all(shape[0] == 2 and shape[1] in lengths and grad and low >= 0 for shape, grad, low in calls), calls
    assert imitation.q_net.encoder.take_placement_log_probs() is None  # flying (no grad) sampled nothing
    calls.clear()
    plain = Imitation(_spec("agdqn"))
    plain.dataset = imitation.dataset
    plain.train(2)
    assert calls == [], "without placement noise the imitation loss is the cross-entropy alone"


def test_policy_overrides_reach_the_imitated_policy():
    spec = _spec("agdqn", policy_overrides={"remedies": ["centre"]})
    assert tuple(Imitation(spec).policy.remedies) == ("centre",)
    assert main(["ceiling", "--policy-set", "nonsense"]) == 2


def test_the_glimpse_usage_flies_the_final_tests_episodes():
    imitation = Imitation(_spec("agdqn"))
    layouts = ceiling_module()._EvalLayouts(
        gym.make("UAVObstacleAvoidanceSmall-v0", **{**imitation.env_kwargs, "layout_split": "eval"}))
    for k in range(3):  # the final test flies eval layout k from reset seed k
        first, _ = layouts.reset(seed=123)
        expected, _ = imitation.eval_env.reset(seed=k, options={"layout": k})
        np.testing.assert_array_equal(first, expected)
    usage = imitation.glimpse_usage(2)
    assert 0 <= usage["centre_seen"] <= 1 and usage["spread_px"] >= 0
    with pytest.raises(CeilingError, match="needs a policy with glimpses"):
        Imitation(_spec("drqn")).glimpse_usage(1)


def ceiling_module():
    from sb3_agdqn.experiments import ceiling

    return ceiling


def _targeted(**kw):
    imitation = Imitation(_spec("agdqn", placement_target_coef=1.0, **kw))
    imitation.dataset = [imitation.fly(imitation.train_env, k, k, beta=1.0) for k in range(3)]
    return imitation


def test_the_placement_target_labels_each_frame_and_adds_its_loss(monkeypatch):
    imitation = _targeted()
    for episode in imitation.dataset:
        assert episode.regions is not None and episode.regions.shape == (len(episode.frames), 4)
    assert any(np.isfinite(e.regions).all(axis=1).any() for e in imitation.dataset), "no frame with an obstacle"
    calls = []
    target_loss = ceiling_module().placement_target_loss

    def recording(maps, regions, mask, centres_x, centres_y):
        loss, mass = target_loss(maps, regions, mask, centres_x, centres_y)
        calls.append((maps.shape, maps.requires_grad, regions.shape, float(loss.detach())))
        return loss, mass

    monkeypatch.setattr(ceiling_module(), "placement_target_loss", recording)
    assert np.isfinite(imitation.train(3))
    assert len(calls) == 3 and all(grad and maps[:2] == regions[:2] for maps, grad, regions, _ in calls), calls
    assert 0 < imitation.target_mass <= 1
    encoder = imitation.q_net.encoder
    assert encoder.take_placement_maps() is None and not encoder.record_placement_maps  # nothing left behind
    # The imitation loss is the cross-entropy plus the coefficient times the target, on the same batch.
    imitation.rng, imitation.spec.placement_target_coef = np.random.default_rng(5), 2.0
    state = {k: v.clone() for k, v in imitation.q_net.state_dict().items()}
    imitation.optimizer = th.optim.SGD(imitation.q_net.parameters(), lr=0.0)
    with_target = imitation.train(1)
    imitation.q_net.load_state_dict(state)
    imitation.rng, imitation.spec.placement_target_coef = np.random.default_rng(5), 0.0
    assert imitation.train(1) == pytest.approx(with_target - 2.0 * calls[-1][3], rel=1e-5)


def test_the_placement_target_raises_the_maps_mass_on_the_obstacle_ahead():
    imitation = _targeted(learning_rate=3e-3)
    imitation.dataset = [e for e in imitation.dataset if np.isfinite(e.regions).all(axis=1).any()][:1]
    masses = []
    for _ in range(15):
        imitation.train(1)
        masses.append(imitation.target_mass)
    assert masses[-1] > masses[0] + 0.05, masses


def test_the_nearest_obstacle_target_labels_frames_with_its_own_region():
    imitation = _targeted(placement_target="nearest_obstacle")
    episode = imitation.dataset[0]
    env = imitation.train_env
    env.reset(seed=0, options={"layout": 0})
    np.testing.assert_allclose(episode.regions[0], env.nearest_obstacle_region(), rtol=1e-6)
    assert np.isfinite(imitation.train(2))
    with pytest.raises(CeilingError, match="`placement_target` must be one of"):
        _spec("agdqn", placement_target_coef=1.0, placement_target="nearest")
    chase = Imitation(_spec("agdqn", placement_target_coef=1.0,
                            env_overrides=dict(image_size=36, camera_height=1.0)))
    with pytest.raises(CeilingError, match="'obstacle_ahead': the env's info has no such key"):
        chase.fly(chase.train_env, 0, 0, beta=1.0)


@pytest.mark.parametrize("overrides", [dict(encoder="drqn"), dict(policy_overrides={"remedies": ["centre"]})])
def test_the_placement_target_needs_saliency_maps(overrides):
    spec = _spec(**{"encoder": "agdqn", "placement_target_coef": 1.0, **overrides})
    with pytest.raises(CeilingError, match="needs the agdqn encoder with the remedy 'saliency'"):
        Imitation(spec)
