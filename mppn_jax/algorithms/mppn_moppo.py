"""MPPN-MORL with party-selective MOPPO (paper App. D.5, Alg. 3, Table 5; docs/method.md §10).

``mppn``'s ranking (with the run's fill key, ``Config.fill``) and negotiation, plus a PPO
refinement of a subset of the DE offspring before they are evaluated (``policy_gradient=True``;
the engine runs it through ``mppn_jax.rl.moppo``, configured by ``Config``'s ``moppo_*`` and
``ppo_*`` fields).
"""

from __future__ import annotations

from types import MappingProxyType

from mppn_jax.algorithms import mppn

VARIANTS = MappingProxyType({fill: a._replace(name="mppn_moppo", policy_gradient=True)
                             for fill, a in mppn.VARIANTS.items()})
ALGORITHM = VARIANTS[mppn.DEFAULT_FILL]
