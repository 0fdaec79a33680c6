"""The one error type for bad input, shared by ``envs`` and ``mppn_jax`` (a leaf module).

It lives here, at the bottom, so that ``envs`` imports nothing from ``mppn_jax``;
``mppn_jax.ConfigError`` is this class.
"""


class ConfigError(ValueError):
    """A config field (or a file around a run) has a value outside its allowed range.

    The message names the field, the value and the allowed values, in one line.
    """


class UnknownEnvOption(ConfigError, TypeError):
    """An env option the env does not take: also a ``TypeError``, what Python raises for an
    unexpected keyword argument."""
