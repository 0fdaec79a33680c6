"""Deterministic policies over a flat parameter vector (docs/method.md §5: a solution is θ).

Two kinds: ``"mlp"`` (hidden layers of ``hidden_sizes``, the paper-fidelity default) and
``"linear"`` (one affine layer, the ARS policy class of Mania et al. 2018). The policy is a flax
``nn.Module``; variation works on ``ravel_pytree`` of its parameters, so a member of the
population is one row ``(D,)``. Continuous envs get ``tanh`` outputs in [-1, 1] (the env maps
them to its actuator range), for both kinds: a linear policy is an affine map squashed into the
action box. Discrete envs take the argmax of the logits.
"""

from __future__ import annotations

import dataclasses
from typing import Callable, Sequence, Tuple

import flax.linen as nn
import jax
import jax.numpy as jnp
from jax.flatten_util import ravel_pytree

ACTIVATIONS = {"tanh": jnp.tanh, "relu": jax.nn.relu, "elu": jax.nn.elu, "gelu": jax.nn.gelu}
POLICIES = ("mlp", "linear")


class MLP(nn.Module):
    """Plain MLP with Glorot-normal kernels and zero biases."""

    hidden_sizes: Sequence[int]
    output_size: int
    activation: str = "tanh"

    @nn.compact
    def __call__(self, x):
        act = ACTIVATIONS[self.activation]
        init = nn.initializers.glorot_normal()
        for h in self.hidden_sizes:
            x = act(nn.Dense(h, kernel_init=init)(x))
        return nn.Dense(self.output_size, kernel_init=init)(x)


@dataclasses.dataclass(frozen=True)
class Policy:
    """A flat-parameter policy.

    Attributes:
        num_params: D, length of θ.
        init: ``key -> (D,)`` one initial θ.
        apply: ``(θ (D,), obs (obs_size,)) -> action`` (int32 scalar if discrete, else
            ``(action_size,)`` in [-1, 1]).
        prepare: ``θ -> params`` (the layer pytree); with ``apply_prepared`` it lets a rollout
            unflatten θ once per episode instead of once per step.
        apply_prepared: ``(params, obs) -> action``; ``apply(θ, o) == apply_prepared(prepare(θ), o)``.
        apply_raw: ``(params, obs) -> output`` of the network before the action map: the
            logits (discrete) or the pre-``tanh`` values (continuous). A stochastic head
            (``mppn_jax.rl.ppo``) builds its distribution on it, so that the deterministic
            ``apply`` is the distribution's mode.
    """

    num_params: int
    init: Callable[[jax.Array], jax.Array]
    apply: Callable[[jax.Array, jax.Array], jax.Array]
    prepare: Callable[[jax.Array], object]
    apply_prepared: Callable[[object, jax.Array], jax.Array]
    apply_raw: Callable[[object, jax.Array], jax.Array] = None


def make_policy(
    observation_size: int,
    action_size: int,
    num_actions: int | None,
    hidden_sizes: Tuple[int, ...] = (64, 64),
    activation: str = "tanh",
    kind: str = "mlp",
) -> Policy:
    """Build a policy for an env's sizes.

    Args:
        observation_size: input size.
        action_size: continuous action dimensions (ignored when discrete).
        num_actions: number of discrete actions, or ``None`` for continuous control.
        hidden_sizes: hidden layer widths (``"mlp"`` only).
        activation: one of ``ACTIVATIONS`` (``"mlp"`` only).
        kind: ``"mlp"`` or ``"linear"`` (no hidden layer).

    Returns:
        A ``Policy``.
    """
    if kind not in POLICIES:
        raise ValueError(f"policy: got {kind!r}; allowed: {' | '.join(POLICIES)}")
    discrete = num_actions is not None
    hidden = tuple(hidden_sizes) if kind == "mlp" else ()
    module = MLP(hidden, num_actions if discrete else action_size, activation)
    dummy = jnp.zeros((observation_size,), jnp.float32)
    template = jax.eval_shape(module.init, jax.random.key(0), dummy)
    flat_template, unravel = ravel_pytree(
        jax.tree_util.tree_map(lambda s: jnp.zeros(s.shape, s.dtype), template)
    )

    def init(key):
        return ravel_pytree(module.init(key, dummy))[0]

    def apply_prepared(params, obs):
        out = module.apply(params, obs)
        if discrete:
            return jnp.argmax(out).astype(jnp.int32)
        return jnp.tanh(out)

    def apply(theta, obs):
        return apply_prepared(unravel(theta), obs)

    return Policy(num_params=int(flat_template.shape[0]), init=init, apply=apply, prepare=unravel,
                  apply_prepared=apply_prepared, apply_raw=module.apply)
