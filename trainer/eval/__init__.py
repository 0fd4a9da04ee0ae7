"""Evaluation of checkpoints of any method: ``stillbox-train eval`` (:mod:`.evaluate`), the
PoseNet evaluation (:mod:`.posenet`), N-frame window scoring shared by the studies
(:mod:`.windows`) and bootstrap intervals (:mod:`.bootstrap`). Metrics themselves:
:mod:`trainer.metrics`; the studies that train and compare rows: :mod:`trainer.studies`."""
