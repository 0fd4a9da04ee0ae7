"""The disk edge: the dataset schema and reader (:mod:`.index`, the single owner of
``metadata.json`` and ``dataset.json``; :mod:`.schema` checks them), the atomic writer
(:mod:`.writer`), frame decoding (:mod:`.decode`), OpenEXR depth (:mod:`.exr`) and what
``--overwrite`` may delete (:mod:`.ownership`). stdlib + numpy only: the trainer imports it."""
