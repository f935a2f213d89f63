"""
The frames of :mod:`sb3_agdqn.visualize`: what one step recorded (:class:`StepRecord`), where the glimpses
were (:func:`glimpse_boxes`), how a frame is drawn (:func:`draw_frame`, glimpse boxes, heat maps, the text
panel) and how frames become a GIF / MP4 or a strip. Nothing here runs a model.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch as th

from sb3_agdqn.agdqn.agdqn import AGDQN
from sb3_agdqn.nets.agdqn.spatial_transformer import glimpse_theta

VIDEO_EXTENSIONS = (".gif", ".mp4")

# Layout of a frame (pixels).
_PANEL_MIN_WIDTH = 256
_LINE = 18
_MARGIN = 8
_GAP = 4
_BACKGROUND = (24, 24, 28)
_TEXT = (235, 235, 235)
_DIM = (150, 150, 150)
_HIGHLIGHT = (255, 210, 60)
_FONT = cv2.FONT_HERSHEY_SIMPLEX
_FONT_SCALE = 0.45
# The colormap's darkest end is cut off: boxes must stay visible on the dark floor of the UAV course.
_CMAP_LOW = 0.25


@dataclass
class StepRecord:
    """
    What the model saw and did at one step (or, with ``action=None``, the observation after the last step).

    :param image: the observation as the env returned it, as RGB ``(H, W, 3)`` uint8
    :param step: the step index t (0 = first action)
    :param q_values: ``(n_actions,)`` Q-values at this step (``None`` on the final frame)
    :param action: the action taken (``None`` on the final frame)
    :param reward: the reward that action earned
    :param episode_return: undiscounted return including this step's reward
    :param glimpse_locations: AG-DQN: ``(K, 2)`` glimpse centres ``(x, y)`` in [-1, 1] used at this step
    :param attention_weights: AG-DQN ``(K,)`` over glimpses, DARQN ``(L,)`` over feature-map cells
    :param glimpse_size: AG-DQN: the glimpse side in pixels (the encoder's diagnostics)
    :param grid_hw: DARQN: the ``(h, w)`` feature map the attention weights are laid out on
    :param top_down: the env's top-down map before the action (after the last one on the final frame)
    :param outcome: on the final frame: "success", "collision", "time limit" or "terminated"
    :param info: the env's info dict after the step (after reset for the first frame's map)
    """

    image: np.ndarray
    step: int
    q_values: np.ndarray | None = None
    action: int | None = None
    reward: float | None = None
    episode_return: float = 0.0
    glimpse_locations: np.ndarray | None = None
    attention_weights: np.ndarray | None = None
    glimpse_size: int | None = None
    grid_hw: tuple[int, int] | None = None
    top_down: np.ndarray | None = None
    outcome: str | None = None
    info: dict[str, Any] | None = None


# ------------------------------------------------------------------------------------------ geometry
def glimpse_boxes(
    locations: np.ndarray | th.Tensor, glimpse_size: int | tuple[int, int], image_hw: tuple[int, int]
) -> np.ndarray:
    """
    Pixel boxes of glimpses, read off the Spatial Transformer's own affine matrices.

    With ``align_corners=False`` the normalised coordinate u in [-1, 1] is the pixel-edge coordinate
    ``(u + 1) * W / 2`` and the sampling grid spans ``u = x +- theta[0, 0]`` (edges, not pixel centres), so
    a glimpse centred at ``(0, 0)`` of a 64x64 image with g = 16 covers the pixels ``[24, 40)`` in both axes.

    :param locations: ``(K, 2)`` (or ``(B, K, 2)``) centres ``(x, y)`` in [-1, 1], (-1, -1) = top-left edge
    :param glimpse_size: g, or ``(g_h, g_w)``
    :param image_hw: ``(H, W)`` of the image the glimpses are cut from
    :return: ``(K, 4)`` (or ``(B, K, 4)``) float boxes ``(x0, y0, x1, y1)`` in pixels, half-open
        ``[x0, x1) x [y0, y1)``; they may reach outside the image (zero padding there)
    """
    loc = th.as_tensor(np.asarray(locations, dtype=np.float64) if not th.is_tensor(locations) else locations)
    loc = loc.detach().double().cpu()
    batched = loc.dim() == 3
    if not batched:
        loc = loc.unsqueeze(0)
    if loc.dim() != 3 or loc.shape[-1] != 2:
        raise ValueError(f"`locations` must have shape (K, 2) or (B, K, 2), got {tuple(loc.shape)}")
    gh, gw = (glimpse_size, glimpse_size) if isinstance(glimpse_size, int) else glimpse_size
    h, w = image_hw
    theta = glimpse_theta(loc, (gh, gw), (h, w))  # (B, K, 2, 3)
    cx, cy = theta[..., 0, 2], theta[..., 1, 2]
    sx, sy = theta[..., 0, 0], theta[..., 1, 1]
    boxes = th.stack(
        [(cx - sx + 1) * w / 2, (cy - sy + 1) * h / 2, (cx + sx + 1) * w / 2, (cy + sy + 1) * h / 2], dim=-1
    ).numpy()
    return boxes if batched else boxes[0]


# ------------------------------------------------------------------------------------------ drawing
def _colours(values: np.ndarray) -> np.ndarray:
    """RGB colours (N, 3) uint8 of values in [0, 1] (TURBO colormap without its darkest end)."""
    scaled = (_CMAP_LOW + (1 - _CMAP_LOW) * np.clip(values, 0, 1)) * 255
    lut = cv2.applyColorMap(scaled.astype(np.uint8).reshape(-1, 1), cv2.COLORMAP_TURBO)  # BGR
    return lut.reshape(-1, 3)[:, ::-1].copy()


def _relative(weights: np.ndarray) -> np.ndarray:
    top = float(np.max(weights)) if weights.size else 0.0
    return weights / top if top > 0 else np.zeros_like(weights)


def draw_glimpses(
    canvas: np.ndarray, boxes: np.ndarray, weights: np.ndarray | None, scale: int, labels: bool = True
) -> np.ndarray:
    """
    Draw glimpse boxes (image pixels, half-open) on an image upscaled ``scale`` times, in place.

    The lines lie inside each box (a box's outermost pixels are its border), so a box covering image pixels
    ``[x0, x1)`` is drawn exactly over upscaled pixels ``[x0 * scale, x1 * scale)``. Colour and thickness
    grow with the attention weight relative to the largest one; the strongest glimpse is drawn last (on top).

    :param canvas: ``(H * scale, W * scale, 3)`` uint8 RGB image
    :param boxes: ``(K, 4)`` boxes ``(x0, y0, x1, y1)`` from :func:`glimpse_boxes`
    :param weights: ``(K,)`` attention weights, or ``None`` (all drawn alike)
    :param scale: the upscaling factor of ``canvas``
    :param labels: write each glimpse's index in its top-left corner
    :return: ``canvas``
    """
    k = len(boxes)
    relative = np.ones(k) if weights is None else _relative(np.asarray(weights, dtype=np.float64))
    colours = _colours(relative)
    max_thickness = max(1, min(3, scale))
    for i in np.argsort(relative, kind="stable"):
        x0, y0, x1, y1 = (round(v * scale) for v in boxes[i])
        thickness = 1 + round((max_thickness - 1) * float(relative[i]))
        colour = tuple(int(c) for c in colours[i])
        for inset in range(thickness):
            if x1 - 1 - inset <= x0 + inset or y1 - 1 - inset <= y0 + inset:
                break
            cv2.rectangle(canvas, (x0 + inset, y0 + inset), (x1 - 1 - inset, y1 - 1 - inset), colour, 1)
        if labels:
            origin = (x0 + thickness + 1, y0 + thickness + 10)
            cv2.putText(canvas, str(i), origin, _FONT, 0.35, (0, 0, 0), 2, cv2.LINE_AA)
            cv2.putText(canvas, str(i), origin, _FONT, 0.35, colour, 1, cv2.LINE_AA)
    return canvas


def draw_heatmap(canvas: np.ndarray, weights: np.ndarray, feature_map_hw: tuple[int, int]) -> np.ndarray:
    """
    Blend DARQN's attention over the feature-map cells onto the upscaled image, in place.

    The weights are reshaped to the CNN's ``(h, w)`` feature map (row-major, as the encoder flattens it)
    and upsampled with nearest neighbours, so each cell stays a visible block; the overlay's opacity grows
    with the weight relative to the largest one (unattended parts keep the camera image).

    :param canvas: ``(H', W', 3)`` uint8 RGB image
    :param weights: ``(h * w,)`` attention weights
    :param feature_map_hw: ``(h, w)`` of the feature map
    :return: ``canvas``
    """
    h, w = feature_map_hw
    relative = _relative(np.asarray(weights, dtype=np.float64).reshape(h, w))
    heat = cv2.resize(
        relative.astype(np.float32), (canvas.shape[1], canvas.shape[0]), interpolation=cv2.INTER_NEAREST
    )
    colour = _colours(heat.reshape(-1)).reshape(*heat.shape, 3).astype(np.float32)
    alpha = (0.6 * heat)[..., None]
    canvas[...] = np.clip(canvas * (1 - alpha) + colour * alpha, 0, 255).astype(np.uint8)
    return canvas


def _put(panel: np.ndarray, text: str, x: int, line: int, colour: tuple[int, int, int] = _TEXT) -> None:
    cv2.putText(panel, text, (x, _MARGIN + 12 + line * _LINE), _FONT, _FONT_SCALE, colour, 1, cv2.LINE_AA)


def _colour_bar(panel: np.ndarray, x: int, line: int, width: int) -> None:
    y = _MARGIN + 3 + line * _LINE
    bar = _colours(np.linspace(0, 1, width))
    panel[y : y + 10, x : x + width] = bar[None]


def _describe(model: AGDQN) -> str:
    described = model.policy.q_net.encoder.describe()
    if described is not None:
        return described
    return "DRQN" if model.policy.is_recurrent else "Double DQN"


def _text_panel(
    record: StepRecord, width: int, title: str, action_names: Sequence[str], n_lines: int
) -> np.ndarray:
    panel = np.full((2 * _MARGIN + n_lines * _LINE, width, 3), _BACKGROUND, np.uint8)
    _put(panel, title, _MARGIN, 0, _DIM)
    if record.q_values is None:
        _put(panel, f"step {record.step}: episode over ({record.outcome})", _MARGIN, 1, _HIGHLIGHT)
        _put(panel, f"return {record.episode_return:+.1f}", _MARGIN, 2)
        distance = (record.info or {}).get("flight_distance")
        if distance is not None:
            _put(panel, f"flight distance {float(distance):.1f} m", _MARGIN, 3)
        return panel
    assert record.action is not None
    _put(panel, f"step {record.step}   action: {action_names[record.action]}", _MARGIN, 1, _HIGHLIGHT)
    q = record.q_values
    span = float(q.max() - q.min())
    bar_x, bar_w = _MARGIN + 150, width - 2 * _MARGIN - 150
    for a, value in enumerate(q):
        line = 2 + a
        chosen = a == record.action
        colour = _HIGHLIGHT if chosen else _TEXT
        _put(panel, f"{'>' if chosen else ' '} Q {action_names[a]:<8} {value:+.3f}", _MARGIN, line, colour)
        if bar_w > 4:
            length = 2 + int((bar_w - 2) * ((value - q.min()) / span if span > 0 else 1.0))
            y = _MARGIN + 3 + line * _LINE
            cv2.rectangle(panel, (bar_x, y), (bar_x + length - 1, y + 9), colour, -1)
    line = 2 + len(q)
    _put(panel, f"reward {record.reward:+.1f}   return {record.episode_return:+.1f}", _MARGIN, line)
    if record.attention_weights is not None and record.attention_weights.size:
        w = record.attention_weights
        _put(panel, f"attention max {w.max():.2f} (uniform {1 / w.size:.2f})", _MARGIN, line + 1)
        _put(panel, "low", _MARGIN, line + 2, _DIM)
        _colour_bar(panel, _MARGIN + 32, line + 2, max(10, width - 2 * _MARGIN - 72))
        _put(panel, "high", width - _MARGIN - 34, line + 2, _DIM)
    return panel


def draw_frame(
    record: StepRecord,
    model: AGDQN,
    scale: int = 4,
    action_names: Sequence[str] | None = None,
    map_height: int | None = None,
) -> np.ndarray:
    """
    Compose one frame: upscaled camera image with glimpses / attention, text panel below, map beside.

    :param record: a step of :func:`record_episode`
    :param model: the model that produced it (for the glimpse size and the encoder kind)
    :param scale: integer upscaling of the camera image (nearest neighbour)
    :param action_names: one name per action (default ``a0, a1, ...``)
    :param map_height: height of the top-down map (default: camera plus panel height)
    :return: ``(H, W, 3)`` uint8 RGB frame; every record of an episode gives the same size
    """
    if scale < 1:
        raise ValueError(f"`scale` must be an integer >= 1, got {scale}")
    n_actions = int(model.action_space.n)  # type: ignore[attr-defined]
    names = list(action_names) if action_names is not None else [f"a{i}" for i in range(n_actions)]
    image_h, image_w = record.image.shape[:2]
    camera = cv2.resize(record.image, (image_w * scale, image_h * scale), interpolation=cv2.INTER_NEAREST)
    if record.action is not None and record.attention_weights is not None and record.grid_hw is not None:
        draw_heatmap(camera, record.attention_weights, record.grid_hw)
    if record.glimpse_locations is not None and record.glimpse_size is not None:
        boxes = glimpse_boxes(record.glimpse_locations, record.glimpse_size, (image_h, image_w))
        draw_glimpses(camera, boxes, record.attention_weights, scale, labels=len(boxes) <= 32)
    width = max(camera.shape[1], _PANEL_MIN_WIDTH)
    if camera.shape[1] < width:  # centre a narrow camera image above the panel
        pad = width - camera.shape[1]
        camera = cv2.copyMakeBorder(
            camera, 0, 0, pad // 2, pad - pad // 2, cv2.BORDER_CONSTANT, value=_BACKGROUND
        )
    # The same number of lines on every frame keeps the frame size constant.
    looks = record.glimpse_size is not None or record.grid_hw is not None  # the encoder reports where it looks
    n_lines = 2 + n_actions + 1 + (2 if looks else 0) + 1
    panel = _text_panel(record, width, _describe(model), names, n_lines)
    left = np.vstack([camera, panel])
    if record.top_down is None:
        return left
    height = map_height or left.shape[0]
    top = record.top_down
    map_width = max(1, round(top.shape[1] * height / top.shape[0]))
    top = cv2.resize(top, (map_width, height), interpolation=cv2.INTER_AREA)
    if height < left.shape[0]:
        top = cv2.copyMakeBorder(top, 0, left.shape[0] - height, 0, 0, cv2.BORDER_CONSTANT, value=_BACKGROUND)
    gap = np.full((left.shape[0], _GAP, 3), _BACKGROUND, np.uint8)
    return np.hstack([left, gap, top[: left.shape[0]]])


# ----------------------------------------------------------------------------------------- writing
def check_video_path(path: str | Path) -> Path:
    path = Path(path)
    if path.suffix.lower() not in VIDEO_EXTENSIONS:
        raise ValueError(
            f"unsupported video extension {path.suffix!r} of {str(path)!r}; use one of {VIDEO_EXTENSIONS}"
        )
    return path


def write_video(frames: Sequence[np.ndarray], path: str | Path, fps: float = 4) -> Path:
    """
    Write frames as a GIF (looping) or an MP4 (H.264), chosen by the file extension.

    MP4 frames are padded to multiples of 16 pixels (what H.264 players expect); GIF frames are kept as they
    are (each quantised to 256 colours by Pillow).

    :param frames: RGB uint8 frames of one shape
    :param path: ``*.gif`` or ``*.mp4``
    :param fps: frames per second
    :return: the path written
    """
    import imageio.v2 as imageio_v2
    import imageio.v3 as iio

    path = check_video_path(path)
    if not frames:
        raise ValueError("`frames` is empty: nothing to write")
    if fps <= 0:
        raise ValueError(f"`fps` must be > 0, got {fps}")
    shape = frames[0].shape
    if any(f.shape != shape for f in frames) or len(shape) != 3 or shape[2] != 3:
        raise ValueError(f"all frames must be RGB of one shape, got {sorted({f.shape for f in frames})}")
    path.parent.mkdir(parents=True, exist_ok=True)
    stack = np.stack([np.asarray(f, dtype=np.uint8) for f in frames])
    if path.suffix.lower() == ".gif":
        # Pillow takes the frame duration in milliseconds; loop=0 repeats forever.
        iio.imwrite(path, stack, extension=".gif", duration=round(1000 / fps), loop=0)
    else:
        h, w = shape[:2]
        pad_h, pad_w = -h % 16, -w % 16
        stack = np.pad(stack, ((0, 0), (0, pad_h), (0, pad_w), (0, 0)), constant_values=_BACKGROUND[0])
        writer = imageio_v2.get_writer(path, format="FFMPEG", fps=fps, codec="libx264", macro_block_size=16)
        try:
            for frame in stack:
                writer.append_data(frame)
        finally:
            writer.close()
    return path


def frame_strip(frames: Sequence[np.ndarray], n: int = 5, gap: int = 6) -> np.ndarray:
    """
    ``n`` frames evenly spaced over an episode (first and last included), side by side.

    :param frames: frames of one episode
    :param n: number of frames in the strip
    :param gap: pixels between frames
    :return: ``(H, n * W + (n - 1) * gap, 3)`` uint8 image
    """
    if not frames:
        raise ValueError("`frames` is empty")
    n = max(1, min(n, len(frames)))
    picks = sorted({round(i * (len(frames) - 1) / max(1, n - 1)) for i in range(n)})
    h = frames[0].shape[0]
    spacer = np.full((h, gap, 3), 255, np.uint8)
    parts: list[np.ndarray] = []
    for i in picks:
        parts += [frames[i], spacer]
    return np.hstack(parts[:-1])
