"""The dataset card every export carries (``<dst>/README.md``): a Hub-ready card for the
export's own layout, made from the source dataset's card.

Its YAML header and its structure, fields and reading sections describe the export
(``configs`` point at the export's files: the tars of a WebDataset export, the scene folders of
an SfMLearner one); "How it was made", "Limitations", "Licence" and "Citation" are the source
card's, with a line saying what exported it. A source without a stillbox card (the original
Still Box, data written before cards) gets the shared limitations and citation and, from its
``dataset.json`` when there is one, the licence of the textures it was made with.
"""

from __future__ import annotations

import json

from .. import __version__
from ..dataset import card_parts as parts
from ..dataset.index import DATASET_FILE, ResolutionRoot
from ..dataset.ownership import is_our_card

COPIED = ("## How it was made", "## Limitations", "## Licence", "## Citation")


def _source(root: ResolutionRoot) -> tuple[dict[str, str], str | None]:
    """(the source card's sections, the textures folder its config names)."""
    base = root.path.parent
    card = base / parts.CARD_FILE
    found = parts.sections(card.read_text(encoding="utf-8")) if is_our_card(card) else {}
    textures = None
    try:
        info = json.loads((base / DATASET_FILE).read_text())
        textures = info["config"]["output"].get("textures_dir")
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        pass
    return found, textures


def export_card(root: ResolutionRoot, *, layout: str, command: str, configs: list[dict],
                n_examples: int, structure: list[str], fields: list[str],
                reading: list[str]) -> str:
    """The card text. ``layout``: a few words ("WebDataset tar shards"); ``command``: what
    exported it (no paths); the three lists: the export's own section bodies."""
    found, textures = _source(root)
    made = found.get("## How it was made")
    if made is None:
        made = ("The source folder carries no stillbox dataset card: how it was made is not "
                "recorded here.")
    default = {"## Limitations": "\n".join(parts.LIMITATIONS),
               "## Licence": "\n".join(parts.licence_lines(textures)),
               "## Citation": "\n".join(parts.citation_lines())}
    res = root.resolution if hasattr(root, "resolution") else None
    lines = [
        parts.yaml_header(parts.hub_metadata(configs, n_examples, textures)),
        parts.CARD_TITLE,
        "",
        f"{layout} of one resolution of a stillbox dataset (synthetic depth-from-motion "
        "sequences: a pinhole camera moving at constant velocity and angular velocity "
        "through random textured primitives inside a textured box, with exact depth, poses "
        "and intrinsics)" + (f", {res} px" if res else "") + ".",
        "",
        "## Structure", "", *structure, "",
        "## Fields", "", *fields, "",
        "## Reading it", "", *reading, "",
        "## How it was made", "",
        f"Exported by stillbox {__version__} with `{command}` from the dataset below.", "",
        made, "",
    ]
    for head in COPIED[1:]:
        lines += [head, "", found.get(head, default[head]), ""]
    return "\n".join(lines)
