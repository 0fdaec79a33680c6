"""The one error type for bad input (a leaf module: everything may import it)."""


class ConfigError(ValueError):
    """A config field (or a file around a run) has a value outside its allowed range.

    The message names the field, the value and the allowed values, in one line.
    """
