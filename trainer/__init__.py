"""stillbox trainer: supervised DepthNet pretraining (Pinard 2017), the unsupervised method
(Pinard 2018, :mod:`trainer.methods.unsupervised`), evaluation and inference. See docs/training.md.
Torch datasets for other training code: :mod:`trainer.datasets`."""

from stillbox_gen import __version__  # one version for the whole distribution

__all__ = ["__version__"]
