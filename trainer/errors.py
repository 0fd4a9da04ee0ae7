"""The trainer's one-line errors, below every module that raises them (the config, the method
registry, the data specs, the checkpoints, the loop), so that none of them imports another
for them."""

#: ``stillbox-train``'s exit code when a run stopped on a non-finite value
#: (:class:`NonFiniteError`; docs/safety.md lists every exit code).
EXIT_NONFINITE = 3


class ConfigError(ValueError):
    """Invalid configuration value; the message is one line naming the field and value."""


class NonFiniteError(FloatingPointError):
    """A weight, gradient, loss or checkpoint tensor is NaN or infinite. One line naming the
    step and the tensor; ``stillbox-train`` exits with :data:`EXIT_NONFINITE`."""
