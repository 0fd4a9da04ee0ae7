"""Evaluation of checkpoints of any method: ``stillbox-train eval`` (:mod:`.evaluate`), the
PoseNet evaluation (:mod:`.posenet`) and the rotation-speed study (:mod:`.study`,
:mod:`.study_report`). Metrics themselves: :mod:`trainer.metrics`."""
