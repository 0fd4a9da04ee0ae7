"""stillbox trainer: supervised DepthNet pretraining (Pinard 2017,
:mod:`trainer.methods.supervised`), the unsupervised method (Pinard 2018,
:mod:`trainer.methods.unsupervised`), evaluation (:mod:`trainer.eval`) and inference. See
docs/training.md; the layout: docs/dev/architecture.md. Torch datasets for other training
code: :mod:`trainer.datasets`."""

from stillbox_gen import __version__  # one version for the whole distribution

__all__ = ["__version__"]
