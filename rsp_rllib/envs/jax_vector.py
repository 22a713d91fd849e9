"""What the array envs stepped by one jitted, vmapped JAX call per step share
(:class:`~rsp_rllib.envs.smax.SMAXVectorEnv`,
:class:`~rsp_rllib.envs.mpe_jax.SpreadJaxVectorEnv`).

A simulator gives jitted ``reset(key) -> (key, state, out)`` and ``step(key, state,
actions) -> (key, state, out)`` whose ``out`` is one flat float32 vector per env (one
device-to-numpy transfer per step for all of them) holding, at ``term_at`` and
``term_at + 1``, the terminated and truncated flags. :func:`vector_functions` vmaps
them over N envs with the reset of finished envs inside the same call, and
:class:`JaxVectorEnv` keeps the keys and states and turns the outputs into
:class:`~rsp_rllib.envs.vector.ArrayStep`.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from rsp_rllib.envs.vector import ArrayObs, ArrayStep, ArrayVectorEnv, check_num_envs

__all__ = ["JaxVectorEnv", "joint_actions", "strong", "vector_functions"]


def strong(tree: Any) -> Any:
    """``tree`` without weak types, so that a step's input and output states have
    the same types (otherwise the second call of a jitted step compiles again)."""
    import jax
    import jax.numpy as jnp

    return jax.tree.map(lambda x: jnp.asarray(x, dtype=x.dtype), tree)


def joint_actions(
    in_episode: bool, agents: Sequence[Any], actions: dict[Any, Any]
) -> np.ndarray:
    """A single JAX env's ``step()`` actions as int64 ``[n]`` in ``agents``' order.

    Raises:
        RuntimeError: If no episode is under way (``in_episode`` False).
        ValueError: If an agent's action is missing or an unknown agent has one.
    """
    if not in_episode:
        raise RuntimeError(
            "The episode is over (or was never started): call reset() before step()."
        )
    if set(actions) != set(agents):
        missing = sorted(set(agents) - set(actions))
        extra = sorted(set(actions) - set(agents), key=str)
        raise ValueError(
            f"step() needs exactly one action per agent {list(agents)}; missing: "
            f"{missing}, unexpected: {extra}."
        )
    return np.fromiter((actions[a] for a in agents), np.int64, len(agents))


def vector_functions(reset: Callable, step: Callable, term_at: int) -> tuple:
    """Jitted, vmapped ``(reset, step)`` over N envs.

    ``reset(keys [N]) -> (keys, states, outputs [N, D])``; ``step(keys, states,
    actions int32 [N, n], active bool [N]) -> (keys, states, outputs [N, 2D])``: each
    active env steps exactly as ``step`` does; an env whose episode ended in this step
    (``out[term_at]`` or ``out[term_at + 1]`` set) is then reset exactly as ``reset``
    does with its next key (the key stream of a single env's ``reset()`` without a
    seed), and its outputs' second half is the reset's. Inactive envs keep key and
    state.
    """
    import jax
    import jax.numpy as jnp

    def select(flag: Any, a: Any, b: Any) -> Any:
        return jax.tree.map(lambda x, y: jnp.where(flag, x, y), a, b)

    def auto_step(key: Any, state: Any, actions: Any, active: Any) -> tuple:
        key1, state1, out = step(key, state, actions)
        done = (out[term_at] + out[term_at + 1]) > 0
        key2, state2, out_reset = reset(key1)
        key_n = select(done, key2, key1)
        state_n = select(done, state2, state1)
        key_n = select(active, key_n, key)
        state_n = select(active, state_n, state)
        return key_n, state_n, jnp.concatenate([out, out_reset])

    return jax.jit(jax.vmap(reset)), jax.jit(jax.vmap(auto_step))


class JaxVectorEnv(ArrayVectorEnv):
    """An :class:`ArrayVectorEnv` whose N envs are one vmapped JAX simulator.

    Subclasses set the :class:`ArrayVectorEnv` attributes, call
    :meth:`_init_jax` and implement :meth:`_arrays`.

    Seeding: env ``i`` of ``reset_arrays(seed)`` starts the key stream
    ``PRNGKey(seed + i)`` (as RLlib seeds its sub-envs); a finished episode is reset
    with the next key of its own stream inside the step that ended it, as the single
    env's ``reset()`` without a seed would; ``reset_arrays(None)`` keeps the episode
    an env started that way.
    """

    #: Raise on an action whose mask entry is 0 (otherwise only ``[0, K)`` is checked).
    strict_actions: bool = False

    def _init_jax(self, sim: Any, num_envs: int, reset_fn: Any, step_fn: Any) -> None:
        """``sim`` has ``key(seed)`` and ``out_dim`` (``D``); the functions are
        :func:`vector_functions`' pair."""
        check_num_envs(num_envs)
        self.num_envs = int(num_envs)
        self._sim = sim
        self._reset_fn, self._step_fn = reset_fn, step_fn
        self._keys: Any = None
        self._states: Any = None
        #: What the agents observe now (their masks check strict actions).
        self._cur: ArrayObs | None = None
        #: Envs whose episode ended in their last step (reset inside it, not
        #: stepped since).
        self._fresh = np.zeros(self.num_envs, bool)

    def _arrays(
        self, flat: np.ndarray
    ) -> tuple[ArrayObs, np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
        """Outputs ``[M, D]`` -> ``(obs, reward float32 [M, n], terminated [M],
        truncated [M], won [M] or None)``."""
        raise NotImplementedError

    def reset_arrays(self, seed: int | None = None) -> ArrayObs:
        import jax
        import jax.numpy as jnp

        sim = self._sim
        if seed is not None:
            keys = jnp.stack([sim.key(int(seed) + i) for i in range(self.num_envs)])
        elif self._keys is None:
            entropy = np.random.SeedSequence().generate_state(self.num_envs)
            keys = jnp.stack([sim.key(int(e) & 0x7FFFFFFF) for e in entropy])
        else:
            keys = self._keys
        fresh = self._fresh if seed is None and self._states is not None else None
        new_keys, new_states, out = self._reset_fn(keys)
        o = self._arrays(np.asarray(out))[0]
        if fresh is not None and fresh.any():
            # An env whose episode ended in its last step was reset then already
            # (with the next key of its stream, as the single env's reset() would
            # do now): keep that episode instead of drawing another one.
            keep = jnp.asarray(fresh)

            def pick(old: Any, new: Any) -> Any:
                mask = keep.reshape((-1,) + (1,) * (new.ndim - 1))
                return jnp.where(mask, old, new)

            new_keys = pick(self._keys, new_keys)
            new_states = jax.tree.map(pick, self._states, new_states)
            idx = np.flatnonzero(fresh)
            o.put(idx, self._cur.take(idx))
        self._keys, self._states = new_keys, new_states
        self._fresh = np.zeros(self.num_envs, bool)
        self._cur = o.take(slice(None))
        return o

    def _check_actions(self, acts: np.ndarray, act_rows: np.ndarray) -> None:
        N, n = self.num_envs, len(self.agent_ids)
        if acts.shape != (N, n):
            raise ValueError(
                f"actions must have shape [num_envs, n_agents] = {[N, n]}, got "
                f"{list(acts.shape)}"
            )
        bad = ((acts < 0) | (acts >= self.n_actions)) & act_rows[:, None]
        if self.strict_actions and not bad.any():
            taken = np.take_along_axis(
                self._cur.avail, np.clip(acts, 0, self.n_actions - 1)[..., None], -1
            )[..., 0]
            bad = (taken == 0) & act_rows[:, None]
        if bad.any():
            i, j = (int(v) for v in np.argwhere(bad)[0])
            raise ValueError(
                f"Action {int(acts[i, j])} of agent {self.agent_ids[j]!r} in env {i} "
                f"is not available in {self.task_name!r}: expected one of "
                f"{np.flatnonzero(self._cur.avail[i, j]).tolist()} (integers in "
                f"[0, {self.n_actions}) whose action_mask entry is 1)."
            )

    def step_arrays(
        self, actions: np.ndarray, active: np.ndarray | None = None
    ) -> ArrayStep:
        if self._states is None:
            raise RuntimeError("call reset_arrays() (or reset()) before stepping")
        acts = np.asarray(actions)
        N = self.num_envs
        act_rows = np.ones(N, bool) if active is None else np.asarray(active, bool)
        self._check_actions(acts, act_rows)
        self._keys, self._states, out = self._step_fn(
            self._keys, self._states, acts.astype(np.int32), act_rows
        )
        flat = np.asarray(out)
        d = self._sim.out_dim
        o, reward, term, trunc, won = self._arrays(flat[:, :d])
        term &= act_rows
        trunc &= act_rows
        done = term | trunc
        reward = np.where(act_rows[:, None], reward, 0.0).astype(np.float32)
        if not act_rows.all():
            still = np.flatnonzero(~act_rows)
            o.put(still, self._cur.take(still))
        self._fresh = np.where(act_rows, done, self._fresh)
        reset = self._arrays(flat[done, d:])[0] if done.any() else None
        step = ArrayStep(
            o, reward, term, trunc, None if won is None else won & act_rows, reset
        )
        self._cur = step.next_obs().take(slice(None))
        return step
