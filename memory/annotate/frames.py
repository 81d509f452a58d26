"""What the page shows of a demonstration: frames as PNG images, action names, and the expert matrix E.

Frames are drawn from the stored observations. A Minigrid 7x7x3 view (LTMB) is drawn as the environment draws the
agent's point of view (:func:`envs.ltmb.render_observation`); any ``H x W x 3`` (or ``H x W``, ``H x W x 1``) uint8
observation, such as Memory Gym's 84x84 RGB frames, is an image already and is sent as it is. E comes from
:func:`memory.tokens.expert_matrix`, so the page never converts timesteps to token positions itself.
"""

from __future__ import annotations

import io
from collections.abc import Sequence
from typing import Any, Literal

import numpy as np
import torch

from memory import tokens

FrameKind = Literal["minigrid", "rgb"]
FRAME_KINDS: tuple[str, ...] = ("minigrid", "rgb")
# Pixels per Minigrid cell: thumbnails in the filmstrip, and the larger view.
TILE = {"thumb": 12, "large": 40}
MINIGRID_ACTIONS = ("left", "right", "forward", "pickup", "drop", "toggle", "done")


def frame_kind(obs_shape: Sequence[int], obs_dtype: str, *, override: str | None = None) -> FrameKind:
    """How to draw observations of this shape and dtype.

    Args:
        obs_shape: one observation's shape.
        obs_dtype: numpy dtype name.
        override: ``"minigrid"`` or ``"rgb"`` to force one.

    Returns:
        ``"minigrid"`` for a uint8 [7, 7, 3] view, ``"rgb"`` for any other uint8 image.

    Raises:
        ValueError: naming the shape and dtype when neither fits (or the override does not).
    """
    shape = tuple(int(s) for s in obs_shape)
    is_image = obs_dtype == "uint8" and (len(shape) == 2 or (len(shape) == 3 and shape[2] in (1, 3)))
    if override is not None:
        if override not in FRAME_KINDS:
            raise ValueError(f"unknown frame kind {override!r}; expected one of {FRAME_KINDS}")
        if override == "minigrid" and (shape != (7, 7, 3) or obs_dtype != "uint8"):
            raise ValueError(f"frames of shape {list(shape)} {obs_dtype} are not Minigrid [7, 7, 3] uint8 views")
        if override == "rgb" and not is_image:
            raise ValueError(f"frames of shape {list(shape)} {obs_dtype} are not H x W x 3 uint8 images")
        return override  # type: ignore[return-value]
    if shape == (7, 7, 3) and obs_dtype == "uint8":
        return "minigrid"
    if is_image:
        return "rgb"
    raise ValueError(
        f"cannot draw observations of shape {list(shape)} and dtype {obs_dtype}: the tool shows Minigrid [7, 7, 3] "
        "uint8 views and H x W x 3 (or H x W) uint8 images"
    )


def render_frame(obs: np.ndarray, kind: FrameKind, *, size: Literal["thumb", "large"] = "thumb") -> np.ndarray:
    """An observation as an RGB uint8 image ``[H, W, 3]``."""
    if kind == "minigrid":
        from envs.ltmb import render_observation

        return render_observation(obs, tile_size=TILE[size])
    img = np.asarray(obs, dtype=np.uint8)
    if img.ndim == 2:
        img = img[:, :, None]
    return np.repeat(img, 3, axis=2) if img.shape[2] == 1 else img


def png_bytes(image: np.ndarray) -> bytes:
    """Encode an RGB uint8 image as PNG."""
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(image, dtype=np.uint8), mode="RGB").save(buf, format="PNG", compress_level=3)
    return buf.getvalue()


def action_names(task: str, num_actions: int, manifest: dict[str, Any]) -> list[str]:
    """Names for the action indices: the manifest's ``action_names``, Minigrid's for LTMB tasks, else the indices."""
    names = manifest.get("action_names")
    if isinstance(names, list) and len(names) == num_actions:
        return [str(n) for n in names]
    from memory.data.tasks import TASKS

    spec = TASKS.get(task)
    if spec is not None and spec.make_env == "envs.ltmb:make_env" and num_actions == len(MINIGRID_ACTIONS):
        return list(MINIGRID_ACTIONS)
    return [str(a) for a in range(num_actions)]


def expert_preview(pairs: Sequence[Sequence[int]] | None, length: int, *, self_pairs: bool = False,
                   recall: str = "observations") -> dict[str, Any]:
    """The expert attention matrix E of one demonstration, in the form the page draws.

    Args:
        pairs: its pairs (``None``: unannotated, E is all zeros).
        length: its number of steps ``T``.
        self_pairs, recall: as :func:`memory.tokens.expert_matrix` (the dataset's task gives ``recall``:
            :attr:`memory.data.tasks.TaskSpec.recall`).

    Returns:
        ``size`` (2T tokens), ``ones`` (the ``[row, col]`` entries of E that are 1: query row, key column),
        ``token_step`` and ``token_kind`` (``"o"`` or ``"a"``) of every token position.
    """
    table = torch.as_tensor(pairs if pairs else np.zeros((0, 2)), dtype=torch.long).reshape(-1, 2)
    E = tokens.expert_matrix(table, length, self_pairs=self_pairs, recall=recall)
    positions = torch.arange(E.shape[0])
    steps = tokens.timestep_of(positions)
    kinds = ["o" if int(tokens.obs_position(int(t))) == int(k) else "a" for k, t in zip(positions, steps)]
    return {
        "size": int(E.shape[0]),
        "ones": E.nonzero().tolist(),
        "token_step": steps.tolist(),
        "token_kind": kinds,
        "self_pairs": bool(self_pairs),
        "recall": recall,
    }
