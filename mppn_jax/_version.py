"""The package version: one place, read by pyproject.toml, ``mppn_jax.__version__`` and every run's ``versions`` record."""

__version__ = "0.1.0"
