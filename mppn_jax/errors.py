"""The one error type for bad input (a leaf module: everything may import it).

``ConfigError`` is defined in ``envs.errors``, below both packages, so that an env option
check and a config check raise the same class.
"""

from envs.errors import ConfigError

__all__ = ["ConfigError"]
