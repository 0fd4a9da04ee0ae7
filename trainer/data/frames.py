"""Single frames with every ground truth a dataset holds: a torch dataset for dense tasks.

One sample per frame of every sequence of a split (:class:`StillboxFrames`), a ``dict`` of CPU
tensors (torch's default collate stacks dicts key by key):

- always: ``rgb (3, H, W) uint8``, ``depth (H, W) float32`` planar z-depth (m), ``K (3, 3)
  float32``, ``T_world_cam (4, 4) float32`` (world = the scene's frame 0 camera), ``key (2,)
  int64`` = (sequence, frame);
- only when every sequence of the split has them (``stillbox-gen generate --outputs ...``,
  docs/format.md "Extra outputs"): ``flow (2, H, W) float32`` forward optical flow to the next
  frame in pixels (du right, dv down; all NaN for a sequence's last frame, which has no next
  frame, and NaN where the flow is undefined), ``normals (3, H, W) float32`` unit, OpenCV
  camera frame, towards the camera, ``instances (H, W) int64`` (0 = walls, i + 1 = primitive
  i of the scene description, 65535 = nothing hit).

No augmentation: flips would have to transform flow and normals too. The numpy -> torch layout
change goes through :func:`trainer.data.pairs.hwc_to_chw`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Dataset

from stillbox_gen.dataset.extras import OUTPUTS
from stillbox_gen.dataset.index import DatasetError, open_resolution_root

from .pairs import hwc_to_chw


class StillboxFrames(Dataset):
    """Every frame of split ``split`` of resolution root ``root`` (ours or the original Still
    Box), in sequence then frame order; ``outputs``: the optional keys of the module docstring
    the split has (read-only, in ``OUTPUTS`` order)."""

    def __init__(self, root: str | Path, split: str):
        self.seqs = open_resolution_root(root).sequences(split)
        if not self.seqs:
            raise DatasetError(f"split {split!r} of {root} has no sequences")
        self.items = [(s, k) for s, q in enumerate(self.seqs) for k in range(q.length)]
        self.outputs = tuple(o for o in OUTPUTS if all(o in q.outputs for q in self.seqs))

    def __len__(self) -> int:
        return len(self.items)

    def __getitem__(self, index: int) -> dict[str, torch.Tensor]:
        s, k = self.items[index]
        q = self.seqs[s]
        out = {
            "rgb": hwc_to_chw(q.load_image(k)),
            "depth": torch.from_numpy(np.ascontiguousarray(q.load_depth(k), np.float32)),
            "K": torch.from_numpy(q.intrinsics.astype(np.float32)),
            "T_world_cam": torch.from_numpy(q.poses[k].astype(np.float32)),
            "key": torch.tensor([s, k], dtype=torch.int64),
        }
        W, H = q.resolution
        if "flow" in self.outputs:
            flow = (q.load_extra("flow", k) if k < q.length - 1
                    else np.full((H, W, 2), np.nan, np.float32))
            out["flow"] = hwc_to_chw(flow)
        if "normals" in self.outputs:
            out["normals"] = hwc_to_chw(q.load_extra("normals", k))
        if "instances" in self.outputs:
            out["instances"] = torch.from_numpy(q.load_extra("instances", k).astype(np.int64))
        return out
