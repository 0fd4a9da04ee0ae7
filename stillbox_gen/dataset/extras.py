"""The extra ground truth files (``output.outputs``): names, metadata keys, encoding, decoding.

Written beside each frame of a shard (docs/format.md, "Extra outputs"), listed per scene in
``metadata.json`` under the output's own key (absent = not written; the original loaders
ignore extra keys):

- ``flow``: ``Flow_<scene>_<frame>.npy``, ``(H, W, 2) float32`` forward optical flow from frame
  k to frame k+1 in pixels (``[..., 0]`` right, ``[..., 1]`` down; ``world.flow``); one per
  frame but the last (which has no next frame): ``length - 1`` names;
- ``normals``: ``Normals_<scene>_<frame>.npy``, ``(H, W, 3) float32`` unit surface normal in
  the OpenCV camera frame, towards the camera (0 where nothing is hit); ``length`` names;
- ``instances``: ``Instances_<scene>_<frame>.png``, 16-bit greyscale PNG, ``(H, W) uint16``:
  0 = walls, ``i + 1`` = the scene description's primitive ``i``, 65535 = nothing hit
  (``world.label_mesh``); ``length`` names.

stdlib + numpy (+ Pillow for the PNG, imported where used), like :mod:`index`; the files are
decoded by :func:`stillbox_gen.dataset.decode.load_extra`.
"""

from __future__ import annotations

import io
from typing import Any

import numpy as np

from ..core.safepath import check_name

OUTPUTS = ("flow", "normals", "instances")  # = core.config.EXTRA_OUTPUTS, in metadata order
PREFIX = {"flow": "Flow", "normals": "Normals", "instances": "Instances"}
SUFFIX = {"flow": ".npy", "normals": ".npy", "instances": ".png"}
CHANNELS = {"flow": 2, "normals": 3, "instances": None}


def file_name(output: str, scene_pos: int, frame: int) -> str:
    return f"{PREFIX[output]}_{scene_pos:04d}_{frame:02d}{SUFFIX[output]}"


def count(output: str, num_frames: int) -> int:
    """Files of ``output`` per scene: every frame's, but flow has none for the last frame."""
    return num_frames - 1 if output == "flow" else num_frames


def scene_keys(outputs, scene_pos: int, num_frames: int) -> dict[str, list[str]]:
    """The ``metadata.json`` scene-entry keys of ``outputs`` (file names in frame order)."""
    return {o: [file_name(o, scene_pos, k) for k in range(count(o, num_frames))]
            for o in OUTPUTS if o in outputs}


def encode(output: str, array: np.ndarray) -> bytes:
    """The file bytes of one frame's ``output`` (deterministic for identical input)."""
    if output == "instances":
        from PIL import Image

        buf = io.BytesIO()
        Image.fromarray(np.ascontiguousarray(array, dtype=np.uint16)).save(
            buf, format="PNG", compress_level=1)
        return buf.getvalue()
    buf = io.BytesIO()
    np.save(buf, np.ascontiguousarray(array, dtype=np.float32), allow_pickle=False)
    return buf.getvalue()


def entry_problems(e: dict, label: str, shard_dir: str, n: int | None) -> list[str]:
    """Problems of the extra-output keys of one scene entry with ``n`` frames (None: unknown)."""
    out = []
    for o in OUTPUTS:
        if o not in e:
            continue
        names: Any = e[o]
        if not isinstance(names, list):
            out.append(f"{label}: {o} must be a list of file names, got {type(names).__name__}")
            continue
        if n is not None and len(names) != count(o, n):
            out.append(f"{label}: {len(names)} {o} files for {n} frames (expected "
                       f"{count(o, n)})")
        for k, name in enumerate(names):
            try:
                check_name(name, f"{label} {o}[{k}]", shard_dir)
            except ValueError as err:
                out.append(str(err))
                break
            if not name.endswith(SUFFIX[o]):
                out.append(f"{label} {o}[{k}]: {name!r} is not a {SUFFIX[o]} file")
                break
    return out
