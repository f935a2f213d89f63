"""The episode visualiser: glimpse geometry, drawing, what the model used, the CLI and its errors."""

import gymnasium as gym
import imageio.v3 as iio
import numpy as np
import pytest
import torch as th
from helpers import policy_kwargs_for

import uav_env  # noqa: F401  (registers the ids)
from sb3_agdqn import AGDQN
from sb3_agdqn.nets.agdqn.spatial_transformer import SpatialTransformer
from sb3_agdqn.visualize import (
    draw_glimpses,
    draw_heatmap,
    glimpse_boxes,
    main,
    parse_env_kwargs,
    record_episode,
    render_episode,
    write_video,
)

ENV_ID = "UAVObstacleAvoidanceSmall-v0"
# DARQN at 48 px has a 2x2 feature map (1x1 at 36 px), so its heat map has something to show.
IMAGE_SIZE = {"AGDQNPolicy": 36, "DARQNPolicy": 48, "DRQNPolicy": 36}


def make_env(size: int) -> gym.Env:
    return gym.make(ENV_ID, image_size=size, layout_split="eval")


@pytest.fixture(scope="module")
def saved_models(tmp_path_factory):
    """An untrained tiny model per policy, saved to a zip: {policy: (path, image size)}."""
    folder = tmp_path_factory.mktemp("models")
    models = {}
    for policy, size in IMAGE_SIZE.items():
        env = make_env(size)
        kwargs = policy_kwargs_for(policy)
        if policy == "AGDQNPolicy":
            kwargs["lstm_hidden_size"] = 16
        model = AGDQN(policy, env, buffer_size=64, learning_starts=0, policy_kwargs=kwargs, seed=0)
        path = folder / f"{policy}.zip"
        model.save(path)
        env.close()
        models[policy] = (path, size)
        if policy == "AGDQNPolicy":  # the paper's network cuts the glimpses its previous step emitted
            paper = AGDQN(policy, make_env(size), buffer_size=64, policy_kwargs=dict(kwargs, paper=True), seed=0)
            paper.save(folder / "paper.zip")
            models["paper"] = (folder / "paper.zip", size)
    return models


def episode_length(model: AGDQN, size: int, seed: int) -> int:
    """Steps of a greedy episode driven only through the public ``model.predict``."""
    env = make_env(size)
    obs, _ = env.reset(seed=seed)
    state, start, steps, done = None, np.ones(1, dtype=bool), 0, False
    while not done:
        action, state = model.predict(obs, state, start, deterministic=True)
        obs, _, terminated, truncated, _ = env.step(int(action))
        start, steps, done = np.zeros(1, dtype=bool), steps + 1, terminated or truncated
    env.close()
    return steps


# ----------------------------------------------------------------------------------------- geometry
def test_centre_glimpse_box():
    box = glimpse_boxes(np.zeros((1, 2)), 16, (64, 64))
    np.testing.assert_allclose(box, [[24, 24, 40, 40]])


def test_corner_and_batched_boxes():
    # (-1, -1) centres the glimpse on the top-left corner: half of it lies outside the image.
    boxes = glimpse_boxes(th.tensor([[[-1.0, -1.0], [1.0, 0.5]]]), (8, 16), (32, 64))
    np.testing.assert_allclose(boxes, [[[-8, -4, 8, 4], [56, 20, 72, 28]]])


def test_boxes_are_the_pixels_the_spatial_transformer_cuts():
    h, w, g = 40, 56, 8
    image = th.arange(h * w, dtype=th.float32).view(1, 1, h, w)
    x0, y0 = 5, 27  # top-left pixel of a glimpse aligned with the pixel grid
    centre = th.tensor([[[2 * (x0 + g / 2) / w - 1, 2 * (y0 + g / 2) / h - 1]]])
    glimpse = SpatialTransformer(g)(image, centre)[0, 0, 0]
    box = glimpse_boxes(centre[0], g, (h, w))[0]
    np.testing.assert_allclose(box, [x0, y0, x0 + g, y0 + g], atol=1e-5)
    bx0, by0, bx1, by1 = (round(float(v)) for v in box)
    np.testing.assert_allclose(glimpse.numpy(), image[0, 0, by0:by1, bx0:bx1].numpy(), atol=1e-3)


# ------------------------------------------------------------------------------------------ drawing
def test_boxes_drawn_on_exactly_their_upscaled_pixels():
    scale = 3
    canvas = np.zeros((64 * scale, 64 * scale, 3), np.uint8)
    boxes = glimpse_boxes(np.zeros((1, 2)), 16, (64, 64))  # [24, 40) x [24, 40)
    draw_glimpses(canvas, boxes, np.array([1.0]), scale, labels=False)
    lit = canvas.any(axis=2)
    lo, hi = 24 * scale, 40 * scale - 1  # first and last upscaled pixel of the box
    assert lit[lo, lo] and lit[hi, hi] and lit[lo, hi] and lit[hi, lo]
    assert lit[lo, lo : hi + 1].all() and lit[lo : hi + 1, hi].all()
    # nothing outside the box, and its middle is left clear
    outside = lit.copy()
    outside[lo : hi + 1, lo : hi + 1] = False
    assert not outside.any()
    assert not lit[(lo + hi) // 2, (lo + hi) // 2]


def test_stronger_glimpse_gets_a_thicker_line():
    scale = 4
    canvas = np.zeros((64 * scale, 64 * scale, 3), np.uint8)
    boxes = glimpse_boxes(np.array([[-0.5, 0.0], [0.5, 0.0]]), 16, (64, 64))
    draw_glimpses(canvas, boxes, np.array([0.1, 0.9]), scale, labels=False)
    row = 32 * scale
    weak = canvas[row, int(boxes[0, 0]) * scale : int(boxes[0, 0]) * scale + 4].any(axis=1).sum()
    strong = canvas[row, int(boxes[1, 0]) * scale : int(boxes[1, 0]) * scale + 4].any(axis=1).sum()
    assert strong > weak >= 1


def test_heatmap_marks_the_attended_cell():
    canvas = np.full((40, 40, 3), 128, np.uint8)
    draw_heatmap(canvas, np.array([1.0, 0.0, 0.0, 0.0]), (2, 2))  # row-major: the top-left cell
    assert (canvas[:20, :20] != 128).any()
    assert (canvas[20:, :] == 128).all() and (canvas[:, 20:] == 128).all()


# ---------------------------------------------------------------------------------------- recording
@pytest.mark.parametrize("network", ["AGDQNPolicy", "paper"])
def test_recorded_glimpses_are_the_ones_predict_used(saved_models, network):
    path, size = saved_models[network]
    model = AGDQN.load(path, device="cpu")
    records = record_episode(model, make_env(size), seed=1)
    steps, final = records[:-1], records[-1]
    assert final.action is None and final.outcome in ("success", "collision", "time limit")
    # Replay with the public predict: the drawn glimpses are the locations in the state passed into step t (the
    # paper's timing), or in the state step t returns when the glimpses are placed on their own frame (the default).
    env = make_env(size)
    obs, _ = env.reset(seed=1)
    state, start = None, np.ones(1, dtype=bool)
    encoder = model.policy.q_net.encoder
    initial = encoder.init_locations.numpy()
    for t, record in enumerate(steps):
        before = initial if t == 0 else state[-1][0]
        np.testing.assert_array_equal(record.image, obs)
        action, state = model.predict(obs, state, start, deterministic=True)
        used = state[-1][0] if encoder.emits_for_current_frame else before
        np.testing.assert_allclose(record.glimpse_locations, used, atol=1e-6)
        assert record.action == int(action)
        assert record.attention_weights.shape == (4,)
        np.testing.assert_allclose(record.attention_weights.sum(), 1.0, atol=1e-5)
        obs, _, _, _, _ = env.step(int(action))
        start = np.zeros(1, dtype=bool)
    assert len(steps) == episode_length(model, size, seed=1)


@pytest.mark.parametrize("policy", list(IMAGE_SIZE))
def test_render_episode_frames(saved_models, policy):
    path, size = saved_models[policy]
    model = AGDQN.load(path, device="cpu")
    frames = render_episode(model, make_env(size), seed=2, scale=2)
    assert len(frames) == episode_length(model, size, seed=2) + 1
    assert len({f.shape for f in frames}) == 1 and frames[0].dtype == np.uint8
    # camera (2x) above the panel, the top-down map beside it
    assert frames[0].shape[0] > 2 * size and frames[0].shape[1] > 256


def test_stochastic_episode_runs(saved_models):
    path, size = saved_models["DRQNPolicy"]
    model = AGDQN.load(path, device="cpu")
    model.exploration_rate = 1.0
    records = record_episode(model, make_env(size), deterministic=False, seed=0)
    assert all(r.action in (0, 1, 2) for r in records[:-1])


def test_env_with_other_image_size_is_refused(saved_models):
    path, _ = saved_models["AGDQNPolicy"]
    with pytest.raises(ValueError, match="image_size"):
        render_episode(AGDQN.load(path, device="cpu"), make_env(40), seed=0)


# --------------------------------------------------------------------------------------------- CLI
@pytest.mark.parametrize("policy", list(IMAGE_SIZE))
def test_cli_writes_a_readable_gif(saved_models, tmp_path, policy):
    path, size = saved_models[policy]
    out = tmp_path / "episode.gif"
    argv = ["--model", str(path), "--env", ENV_ID, "--env-kwargs", f"image_size:{size}", "--seed", "3"]
    assert main([*argv, "--out", str(out), "--scale", "2", "--fps", "5"]) == 0
    video = iio.imread(out, index=None)
    model = AGDQN.load(path, device="cpu")
    assert video.shape[0] == episode_length(model, size, seed=3) + 1
    expected = render_episode(model, make_env(size), seed=3, scale=2)[0].shape
    assert video.shape[1:] == expected
    assert iio.immeta(out)["duration"] == 200


def test_cli_mp4_several_episodes_and_strip(saved_models, tmp_path):
    path, size = saved_models["AGDQNPolicy"]
    out, strip = tmp_path / "episodes.mp4", tmp_path / "strip.png"
    argv = ["--model", str(path), "--env-kwargs", f"image_size:{size}", "--episodes", "2", "--seed", "5"]
    assert main([*argv, "--out", str(out), "--strip", str(strip), "--strip-frames", "3"]) == 0
    model = AGDQN.load(path, device="cpu")
    lengths = [episode_length(model, size, seed=s) for s in (5, 6)]
    video = iio.imread(out, index=None)
    assert video.shape[0] == sum(lengths) + 2
    assert video.shape[1] % 16 == 0 and video.shape[2] % 16 == 0  # padded for H.264
    frame = render_episode(model, make_env(size), seed=5)[0]
    assert strip.is_file() and iio.imread(strip).shape[0] == frame.shape[0]


@pytest.mark.parametrize(
    ("args", "named"),
    [
        (["--model", "{missing}"], "--model"),
        (["--model", "{model}", "--env", "NoSuchEnv-v0"], "--env"),
        (["--model", "{model}", "--out", "episode.avi"], "--out"),
        (["--model", "{model}", "--env-kwargs", "image_size:36", "no_colon"], "--env-kwargs"),
        (["--model", "{model}", "--env-kwargs", "image_size:36", "n_obstacles:-3"], "--env-kwargs"),
        (["--model", "{model}", "--episodes", "0"], "--episodes"),
        (["--model", "{notzip}"], "--model"),
    ],
)
def test_cli_bad_input_names_the_argument(saved_models, tmp_path, capsys, args, named):
    not_a_zip = tmp_path / "model.zip"
    not_a_zip.write_text("not a zip")
    paths = dict(
        missing=str(tmp_path / "nope.zip"), model=str(saved_models["AGDQNPolicy"][0]), notzip=str(not_a_zip)
    )
    argv = [a.format(**paths) for a in args]
    with pytest.raises(SystemExit) as exit_info:
        main([*argv, "--out", str(tmp_path / "x.gif")] if "--out" not in argv else argv)
    assert exit_info.value.code == 2
    assert f"argument {named}" in capsys.readouterr().err


def test_write_video_rejects_bad_input(tmp_path):
    frame = np.zeros((8, 8, 3), np.uint8)
    with pytest.raises(ValueError, match="extension"):
        write_video([frame], tmp_path / "x.avi", 4)
    with pytest.raises(ValueError, match="empty"):
        write_video([], tmp_path / "x.gif", 4)
    with pytest.raises(ValueError, match="one shape"):
        write_video([frame, np.zeros((8, 9, 3), np.uint8)], tmp_path / "x.gif", 4)


def test_parse_env_kwargs():
    assert parse_env_kwargs(["image_size:36", "layout_split:eval", "obstacle_size:(0.3,0.5)"]) == dict(
        image_size=36, layout_split="eval", obstacle_size=(0.3, 0.5)
    )
