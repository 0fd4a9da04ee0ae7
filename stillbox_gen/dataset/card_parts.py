"""The parts every dataset card shares: the Hugging Face Hub YAML header, licences,
limitations, citation, and paths made portable. Used by the dataset's own card
(:mod:`stillbox_gen.card`) and by the cards copied into exports
(:mod:`stillbox_gen.tools.export_card`).

The header is the Hub's dataset-card metadata (``---`` YAML ``---`` at the top of README.md):
``license``, ``task_categories``, ``size_categories``, ``tags``, ``configs`` (one per
resolution, ``data_files`` per split, in the layout of the folder the card is in) and
``texture_licenses`` (extra key: each bundled photo's licence). It is written by hand (no YAML
library needed): every scalar is a JSON string or number, which YAML reads unchanged;
tests/gen/test_card.py checks it with ``huggingface_hub``'s own card parser.

Cards hold no absolute path, user name or host: :func:`portable_command` and
:func:`portable_path` replace absolute paths by their last component under a placeholder.
"""

from __future__ import annotations

import json
import os
import re
import shlex
from pathlib import PurePath

CARD_FILE = "README.md"
CARD_TITLE = "# stillbox dataset"  # the first line after the YAML header of every card
DATA_LICENSE = "cc0-1.0"  # what stillbox declares for the data it renders from its own textures

TAGS = ["synthetic", "depth-from-motion", "structure-from-motion", "monocular-depth",
        "camera-pose", "still-box", "stillbox"]

# (upper bound exclusive, Hub size category), examples = frames of the largest config
SIZE_CATEGORIES = [(1_000, "n<1K"), (10_000, "1K<n<10K"), (100_000, "10K<n<100K"),
                   (1_000_000, "100K<n<1M"), (10_000_000, "1M<n<10M"),
                   (100_000_000, "10M<n<100M")]

CITATION = r"""@inproceedings{pinard2017endtoend,
  title     = {End-to-end depth from motion with stabilized monocular videos},
  author    = {Pinard, Cl{\'e}ment and Chevalley, Laure and Manzanera, Antoine and Filliat, David},
  booktitle = {ISPRS Annals of the Photogrammetry, Remote Sensing and Spatial Information Sciences},
  volume    = {IV-2/W3},
  pages     = {67--74},
  year      = {2017}
}

@inproceedings{pinard2018learning,
  title     = {Learning structure-from-motion from motion},
  author    = {Pinard, Cl{\'e}ment and Chevalley, Laure and Manzanera, Antoine and Filliat, David},
  booktitle = {Computer Vision -- ECCV 2018 Workshops},
  year      = {2018}
}"""

LIMITATIONS = [
    "- **Synthetic.** Rasterised pinhole images: no lens distortion, noise, motion blur, "
    "rolling shutter, auto exposure, shadows or specular highlights; the only loss is the "
    "JPEG encoding of the frames (depth, poses and intrinsics are exact).",
    "- **Static scenes.** Nothing moves but the camera, which moves at constant velocity and "
    "constant angular velocity within a scene: no independently moving objects, no "
    "accelerations, no handheld or vehicle dynamics.",
    "- **Random worlds without semantics.** Cubes, spheres, cones and tori of random sizes at "
    "random places inside a textured box (apparent size carries no depth cue, on purpose); "
    "no floor, gravity, object classes or layouts of real places.",
    "- **The look.** The scene model is calibrated to the depth distribution and image "
    "statistics measured on the original Still Box's published previews (Lambertian shading "
    "from two world-fixed lights, large photographs on the walls). It does not reproduce the "
    "original's own textures, its glossy and mirror-like objects or its renderer; it is a "
    "re-creation, not a copy of the original data.",
    "- **Depth** is planar z-depth in metres (not range along the ray); scene walls can be "
    "several hundred metres away, beyond the 100 m the original's loaders clip targets to.",
]


def size_category(n_examples: int) -> str:
    for bound, name in SIZE_CATEGORIES:
        if n_examples < bound:
            return name
    return "n>1T" if n_examples >= 10**12 else "100M<n<1B"


def user_textures(textures_dir) -> bool:
    return bool(textures_dir)


def hub_metadata(configs: list[dict], n_examples: int, textures_dir=None) -> dict:
    """The YAML header as a dict: ``configs`` = ``[{"config_name", "data_files": [{"split",
    "path"}]}]`` (the first is the default)."""
    meta: dict = {}
    if user_textures(textures_dir):
        # the photos' own licences apply: the card's Licence section says so
        meta.update(license="other", license_name="user-textures")
    else:
        from ..world.textures import bundled_licences

        meta["license"] = DATA_LICENSE
        meta["texture_licenses"] = [{"id": r["id"], "source": r["source"],
                                     "license": r["licence"]} for r in bundled_licences()]
    meta.update(pretty_name="stillbox synthetic depth-from-motion sequences",
                task_categories=["depth-estimation"], tags=TAGS,
                size_categories=[size_category(n_examples)],
                annotations_creators=["machine-generated"], source_datasets=["original"])
    if configs:
        configs = [dict(c) for c in configs]
        configs[0] = {**configs[0], "default": True}
        meta["configs"] = configs
    return meta


def _scalar(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    return json.dumps(v) if isinstance(v, str) else str(v)


def _emit(key: str, value, pad: str) -> list[str]:
    if isinstance(value, dict):
        lines = [f"{pad}{key}:"]
        for k, v in value.items():
            lines += _emit(k, v, pad + "  ")
        return lines
    if isinstance(value, list) and value and all(isinstance(x, dict) for x in value):
        lines = [f"{pad}{key}:"]
        for item in value:
            sub: list[str] = []
            for k, v in item.items():
                sub += _emit(k, v, pad + "  ")
            sub[0] = pad + "- " + sub[0][len(pad) + 2:]
            lines += sub
        return lines
    if isinstance(value, list):
        return [f"{pad}{key}: [{', '.join(_scalar(x) for x in value)}]"]
    return [f"{pad}{key}: {_scalar(value)}"]


def yaml_header(meta: dict) -> str:
    """``---\\n<YAML>\\n---\\n`` for the top of a README.md."""
    lines = ["---"]
    for k, v in meta.items():
        lines += _emit(k, v, "")
    return "\n".join(lines + ["---", ""])


def licence_lines(textures_dir=None) -> list[str]:
    """The ``## Licence`` section's body."""
    if user_textures(textures_dir):
        return [f"Rendered from the user's photos in `{portable_path(textures_dir)}` (texture "
                "ids `user:<path>`): their licences are those of that collection, not stated "
                "here. Check them before sharing this dataset. Procedural textures and "
                "everything else stillbox wrote (depth, poses, metadata) carry no restriction "
                "from stillbox (its code is MIT)."]
    from ..world.textures import bundled_licences

    lines = [f"The data (images, depth, poses, metadata) are released under "
             f"{DATA_LICENSE.upper()}: stillbox's code (MIT) puts no condition on what it "
             "renders, and every bundled photograph is public domain or CC0. The photos "
             "(texture ids `photo:<name>`, from scikit-image's sample data):",
             "", "| id | source | licence |", "|---|---|---|"]
    lines += [f"| `{r['id']}` | {r['source']} | {r['licence']} |" for r in bundled_licences()]
    lines += ["", "Procedural textures (`proc:<kind>:<n>`) are generated by stillbox's code "
              "from the id alone."]
    return lines


def citation_lines() -> list[str]:
    return ["The method and the original Still Box dataset this re-creates:", "",
            "```bibtex", CITATION, "```"]


# ----------------------------------------------------------------------------- portable paths

_PLACEHOLDER = "<path>"


def portable_path(p) -> str:
    """A relative path unchanged; an absolute (or ``~``) one as ``<path>/<last component>``."""
    s = os.fspath(p)
    if s.startswith("~") or PurePath(s).is_absolute():
        name = PurePath(s.rstrip("/")).name
        return f"{_PLACEHOLDER}/{name}" if name else _PLACEHOLDER
    return s


def portable_command(command: str) -> str:
    """The command line with ``--out``'s value as ``<out>`` and every other absolute path
    made portable (:func:`portable_path`)."""
    try:
        argv = shlex.split(command)
    except ValueError:
        return "stillbox-gen generate ..."
    out: list[str] = []
    after_out = False
    for a in argv:
        if after_out:
            out.append("<out>")
            after_out = False
        elif a == "--out":
            out.append(a)
            after_out = True
        elif a.startswith("--out="):
            out.append("--out=<out>")
        elif "=" in a and a.startswith("-"):
            k, v = a.split("=", 1)
            out.append(f"{k}={portable_path(v)}")
        else:
            out.append(portable_path(a) if ("/" in a or a.startswith("~")) else a)
    return " ".join(x if x in ("<out>", "--out=<out>") or x.startswith(_PLACEHOLDER)
                    else shlex.quote(x) for x in out)


def sections(card: str) -> dict[str, str]:
    """``{"## Heading": text up to the next "## "}`` of a card's body (header dropped)."""
    body = strip_header(card)
    found: dict[str, str] = {}
    for part in re.split(r"(?m)^(?=## )", body):
        if part.startswith("## "):
            head, _, rest = part.partition("\n")
            found[head.strip()] = rest.strip("\n")
    return found


def strip_header(card: str) -> str:
    """The card without its ``---`` YAML header (unchanged when it has none)."""
    if card.startswith("---\n"):
        end = card.find("\n---\n", 4)
        if end >= 0:
            return card[end + 5:].lstrip("\n")
    return card
