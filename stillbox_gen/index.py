"""The dataset reader's old import path, kept because earlier READMEs and every dataset card
written before the generator's rooms documented it (``from stillbox_gen.index import
open_resolution_root``). The module is :mod:`stillbox_gen.dataset.index`; import it from there."""

from .dataset.index import *  # noqa: F403  (the public names, re-exported unchanged)
from .dataset.index import DatasetError, open_resolution_root  # noqa: F401  (the documented ones)
