"""The run machinery: ``Config`` and its resolution into static structure and knobs, building
the problem, the jitted generation step and its compilation, the chunked loop's checkpoints,
run files and logs, results, devices, distributed runs and signals.

Importing this package runs nothing; ``mppn_jax/__init__.py`` calls ``devices.configure()``
before JAX starts.
"""
