"""MP-HalfCheetah on MJX (docs/method.md §9; paper App. C eq. 14–17).

Model: brax's ``half_cheetah.xml`` (Gym v4 model: timestep 0.01, ``frame_skip = 5``, so
``dt = 0.05`` s per control step), observation ``concat(qpos[1:], qvel)`` (17), v4 reset noise
``qpos0 + U(±0.1)``, ``qvel = 0.1 · N(0, 1)``, actions in ``[-1, 1]`` (the ctrl range).

Objectives (per-step, episode mean over the horizon; all maximised):

=======  ====================  ===========================================================
party    name                  per-step term
=======  ====================  ===========================================================
eff      ``forward_speed``     ``|v_x|`` of the torso: ``|x_after − x_before| / dt`` (root slide joint ``qpos[0]``) (eq. 16;
                               the paper's absolute value is kept literally, docs/method.md §9)
eff      ``vertical_speed``    ``−|v_z|`` of the torso, ``|z_after − z_before| / dt`` (eq. 17)
safety   ``energy``            ``−α ‖a‖²`` with ``α = 0.1`` (v4's ``ctrl_cost_weight``) (eq. 14)
safety   ``height_deviation``  ``−|z_torso − z_torso,init|``, the initial height of the episode
                               as the target (eq. 15)
=======  ====================  ===========================================================

Solver settings: the default, ``solver_preset="faithful"``, is the XML's own ``<option>``
(``iterations = 4``) with ``ls_iterations = 8`` instead of MuJoCo's 50, the choice of
docs/fidelity.md §3 (``benchmarks/fidelity.py``: 10 random and 10 smooth fresh episodes): MuJoCo C
steps the XML's trajectories with it bit for bit over 100 steps, and MJX stays as close to C as
with the XML's own settings (within the 20-step tolerances). MJX and C part by step 20 on the
same episodes with every setting: float32 rounding, grown by the env's chaos (C against itself
from a 1e-7 change of qpos parts as often), not the solver (MJX in float64 equals C to 4e-12). The ``"fast"`` preset, the settings of
every run before solver presets existed (the committed grid included), and how it was chosen:

Fast preset: Newton with ``iterations = 3``,
``ls_iterations = 4`` (XML: 4 and 50). A first probe used ``iterations = 1``; at
T = 1000 that diverges for some random MLP policies (1 of 64 went NaN, others reached torso
heights 500 m and |v_x| ≈ 9). An earlier version used ``iterations = 2``, chosen from one 20-step
MJX-vs-C trajectory; over 5 reset draws with random actions, MJX and MuJoCo C with that
setting were 2e-3 to 7e-2 apart in qpos after 20 control steps in 3 episodes (the truncated
solvers' iterates differ, and contacts amplify the difference). With 3 iterations both follow
the XML defaults' trajectories on those episodes (largest gap 5e-3, one episode; the others
≤ 1e-4), at 1.25× the cost of 2 iterations in the MJX rollout. One line-search iteration would
be 1.2× faster again, but MJX's line search then differs from C's on every episode (2e-2 to
5e-1 in qpos after 20 steps). Cost in fidelity, measured in MuJoCo C from v4 reset states
under uniform random actions (8 episodes): ``iterations = 2`` vs the XML defaults max |Δqpos|
= 0.29 after 20 control steps, 2.6 after 200 (random actions are chaotic), max |Δ episode-mean
objective| = 0.09 / 0.18; for ``iterations = 1`` 0.42 / 32 and 0.21 / 1.06; ``iterations = 3``
gave the XML defaults' results on the 5 MJX-vs-C episodes above. MJX with the tuned settings
tracks MuJoCo C with the same settings over 20 steps (``tests/test_mujoco_envs.py``).

Normalisation (episode means, T = 1000): see ``NORMALISATION`` in ``envs/mujoco_base.py`` for
the procedure (``benchmarks/normalisation.py``) and docs/envs.md for the measured
values behind each entry.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco

from envs.base import ObjectiveSpec
from envs.mujoco_base import MujocoEnv, energy, root_speeds


class HalfCheetah(MujocoEnv):
    name = "mp_halfcheetah"
    xml = "half_cheetah.xml"
    frame_skip = 5
    # "faithful" (the default): MJX tracks MuJoCo C (docs/fidelity.md §3, benchmarks/fidelity.py);
    # "fast": the throughput-tuned settings every run before solver presets existed used (module docstring).
    solver_presets = {"faithful": {"ls_iterations": 8}, "fast": {"iterations": 3, "ls_iterations": 4}}
    alpha = 0.1
    party_names = ("efficiency", "safety")
    objectives = (
        ObjectiveSpec("forward_speed", party=0, low=0.0, high=3.4),
        ObjectiveSpec("vertical_speed", party=0, low=-1.3, high=0.0),
        ObjectiveSpec("energy", party=1, low=-0.59, high=0.0),
        ObjectiveSpec("height_deviation", party=1, low=-0.6, high=0.0),
    )

    def setup(self):
        self.torso = mujoco.mj_name2id(self.mj_model, mujoco.mjtObj.mjOBJ_BODY, "torso")

    def sample_initial(self, key):
        kq, kv = jax.random.split(key)
        qpos = self.init_qpos + jax.random.uniform(kq, self.init_qpos.shape, minval=-0.1, maxval=0.1)
        qvel = 0.1 * jax.random.normal(kv, self.init_qvel.shape)
        return qpos, qvel

    def observe(self, p):
        return jnp.concatenate([p.qpos[1:], p.qvel])

    def initial_info(self, p):
        return {"z_init": p.qpos[1]}

    def terms(self, before, after, ctrl, info):
        speed = root_speeds(before, after, self.dt)  # (|v_x|, |v_z|) of the torso
        return {
            "forward_speed": speed[0],
            "vertical_speed": -speed[1],
            "energy": energy(ctrl, self.alpha),
            "height_deviation": -jnp.abs(after.qpos[1] - info["z_init"]),
        }


def make(**options) -> HalfCheetah:
    """Options: ``solver_preset`` (``faithful`` | ``fast`` | ``xml``), ``solver_options``, ``backend``
    (``auto`` | ``mjx`` | ``mujoco``), ``nthread``, ``native_call``."""
    return HalfCheetah(**options)
