"""Variation operators: each one value (``Variation``), kept in a registry (docs/method.md §5).

docs/method.md §5 fixes DE/rand/1/bin as the paper's variation; in policy space, with
thousands of weights, CR = 0.9 moves nearly every weight at once, so the engine also offers two
operators that move parameters more locally:

- ``"de"``: DE/rand/1/bin, per target (``variation/de.py``);
- ``"sbx"``: SBX + polynomial mutation, pymoo's NSGA-II operators (``variation/sbx.py``);
- ``"gaussian"``: ``θ_parent + σ·N(0, I)`` (``variation/gaussian.py``).

Binary tournament (``variation/base.py``): the population handed to variation is in selection
order (best first), so the winner is the candidate with the smaller index; pairs come from
random permutations, as in pymoo's ``TournamentSelection``.

Adding an operator is one file that defines a ``Variation`` and one line in ``_BUILTIN``; a
user's own is passed as ``Config(variation=value)`` or registered with ``register(value)``.
"""

from __future__ import annotations

from typing import Dict, Tuple, Union

from mppn_jax.errors import ConfigError
from mppn_jax.variation import de, gaussian, sbx
from mppn_jax.variation.base import Bounds, Variation, tournament
from mppn_jax.variation.sbx import pm_from_uniforms, sbx_from_uniforms, sbx_pm

_BUILTIN = (de.VARIATION, sbx.VARIATION, gaussian.VARIATION)
_REGISTRY: Dict[str, Variation] = {v.name: v for v in _BUILTIN}


def names() -> Tuple[str, ...]:
    """The registered variation names: the built-in ones first, then the user's, in order."""
    return tuple(_REGISTRY)


def register(variation: Variation) -> Variation:
    """Register ``variation`` under its name, so configs (JSON, ``--variation`` on the command
    line, a resumed checkpoint) can name it. Registering a built-in name again is refused.

    Returns:
        ``variation``, so that ``MY_OP = register(Variation(...))`` reads as one line.
    """
    check(variation)
    if variation.name in {v.name for v in _BUILTIN} and _REGISTRY[variation.name] is not variation:
        raise ConfigError(f"variation.register: got {variation.name!r}; allowed: a name other than "
                          f"the built-in {', '.join(v.name for v in _BUILTIN)}")
    _REGISTRY[variation.name] = variation
    return variation


def unregister(name: str) -> None:
    """Remove the user's operator ``name`` from the registry (the built-in ones stay)."""
    if name in {v.name for v in _BUILTIN}:
        raise ConfigError(f"variation.unregister: got {name!r}; allowed: a name registered by the user")
    _REGISTRY.pop(name, None)


def check(variation: Variation) -> Variation:
    """A ``Variation`` value's fields, checked (one-line ``ConfigError``)."""
    if not isinstance(variation.name, str) or not variation.name:
        raise ConfigError(f"config.variation: got a Variation named {variation.name!r}; allowed: a non-empty name")
    bad = [f for f in ("apply", "knobs", "check") if not callable(getattr(variation, f))]
    if bad:
        raise ConfigError(f"config.variation: {variation.name!r} has non-callable field(s) {bad}; "
                          "allowed: functions (see mppn_jax.variation.base)")
    return variation


def get(variation: Union[str, Variation]) -> Variation:
    """The operator a config names, or the user's own value.

    Raises:
        ConfigError: an unknown name, or a value that is not a ``Variation`` of callables.
    """
    if isinstance(variation, Variation):
        return check(variation)
    if isinstance(variation, str) and variation in _REGISTRY:
        return _REGISTRY[variation]
    raise ConfigError(f"config.variation: got {variation!r}; allowed: None (the env's recommendation) | "
                      f"{' | '.join(names())} or an mppn_jax.variation.Variation value")


def name_of(variation: Union[str, Variation]) -> str:
    """What results and checkpoints call ``variation``."""
    return variation.name if isinstance(variation, Variation) else variation


__all__ = ["Bounds", "Variation", "check", "get", "name_of", "names", "pm_from_uniforms", "register",
           "sbx_from_uniforms", "sbx_pm", "tournament", "unregister"]
