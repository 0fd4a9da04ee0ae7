"""The trainer's one-line configuration error, below every module that raises it (the config,
the method registry, the data specs), so that none of them imports another for it."""


class ConfigError(ValueError):
    """Invalid configuration value; the message is one line naming the field and value."""
