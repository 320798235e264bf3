"""A user's first look at the environment: the world and the observation side by side."""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np

from herdflow.atomic import atomic_file
from herdflow.env.herd_env import HerdEnv
from herdflow.errors import HerdflowError

# Layout of the picture (ours): the newest frame enlarged, the stack below it.
FRAME_ZOOM = 5
STACK_ZOOM = 1.25
GAP_PX = 10
LABEL_PX = 22
LABEL_SCALE = 0.5
BACKGROUND_RGB = (255, 255, 255)
TEXT_RGB = (20, 20, 20)


def _labelled(image: np.ndarray, text: str) -> np.ndarray:
    """``image`` (RGB) with a white label band on top."""
    band = np.full((LABEL_PX, image.shape[1], 3), BACKGROUND_RGB, dtype=np.uint8)
    cv2.putText(band, text, (4, LABEL_PX - 7), cv2.FONT_HERSHEY_SIMPLEX, LABEL_SCALE, TEXT_RGB, 1, cv2.LINE_AA)
    return np.vstack([band, image])


def _grey_to_rgb(frame: np.ndarray, zoom: float) -> np.ndarray:
    size = int(round(frame.shape[1] * zoom)), int(round(frame.shape[0] * zoom))
    big = cv2.resize(frame, size, interpolation=cv2.INTER_NEAREST)
    return np.repeat(big[..., None], 3, axis=2)


def _pad_to(image: np.ndarray, height: int, width: int) -> np.ndarray:
    out = np.full((height, width, 3), BACKGROUND_RGB, dtype=np.uint8)
    out[: image.shape[0], : image.shape[1]] = image
    return out


def env_picture(env: HerdEnv, observation: np.ndarray) -> np.ndarray:
    """The world (left) and ``observation`` (right: newest frame, then the stack) as RGB."""
    world = _labelled(env.render(), f"world: {env.batch.maps[0].scenario.name}")
    newest = _labelled(_grey_to_rgb(observation[-1], FRAME_ZOOM), "observation (newest frame)")
    frames = [_grey_to_rgb(f, STACK_ZOOM) for f in observation]
    gap = np.full((frames[0].shape[0], GAP_PX // 2, 3), BACKGROUND_RGB, dtype=np.uint8)
    strip = frames[0]
    for f in frames[1:]:
        strip = np.hstack([strip, gap, f])
    strip = _labelled(strip, "stack, oldest to newest")
    width = max(newest.shape[1], strip.shape[1])
    right = np.vstack([_pad_to(newest, newest.shape[0], width), _pad_to(strip, strip.shape[0], width)])
    height = max(world.shape[0], right.shape[0])
    spacer = np.full((height, GAP_PX, 3), BACKGROUND_RGB, dtype=np.uint8)
    return np.hstack([_pad_to(world, height, world.shape[1]), spacer, _pad_to(right, height, width)])


def save_env_picture(
    scenario: str | os.PathLike,
    out: str | os.PathLike,
    seed: int = 0,
    n_sheep: int | None = None,
    steps: int = 0,
    field: str | os.PathLike | None = None,
    params: str | os.PathLike | None = None,
) -> None:
    """Reset an episode of ``scenario`` with ``seed``, take ``steps`` random actions (drawn
    from the seed), and write the picture of :func:`env_picture` to ``out`` (PNG).

    :raises HerdflowError: on a bad scenario, field or params file, or a bad count
    """
    if steps < 0:
        raise HerdflowError(f"steps: must be >= 0, got {steps}")
    env = HerdEnv.from_scenario(scenario, render_mode="rgb_array", n_sheep=n_sheep, field=field, params=params)
    observation, _ = env.reset(seed=seed)
    env.action_space.seed(seed)
    for _ in range(steps):
        observation, _, terminated, truncated, _ = env.step(env.action_space.sample())
        if terminated or truncated:
            break
    picture = env_picture(env, observation)
    ok, data = cv2.imencode(".png", cv2.cvtColor(picture, cv2.COLOR_RGB2BGR))
    if not ok:
        raise HerdflowError(f"{out}: could not encode the PNG")
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with atomic_file(out, "wb") as stream:
        stream.write(data.tobytes())
