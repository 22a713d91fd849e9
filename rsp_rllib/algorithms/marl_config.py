"""What every config of this package adds to RLlib's: tasks, agents, RSP options."""

from __future__ import annotations

from typing import Any

from ray.rllib.algorithms.algorithm_config import NotProvided

from rsp_rllib import constants as C
from rsp_rllib.algorithms.rsp_options import RSPOptions
from rsp_rllib.algorithms.wiring import (
    EnvToModuleFactory,
    prepend_pieces,
    resolve_agent_ids,
)


def map_to_shared(agent_id: Any, episode: Any = None, **kwargs: Any) -> str:
    """policy_mapping_fn: every agent uses the one shared module."""
    return C.SHARED_MODULE_ID


class MARLConfigMixin:
    """Mixin for an ``AlgorithmConfig`` subclass: ``.task()``, agent ids, ``.rsp()``.

    The RSP options live in ``learner_config_dict["rsp"]`` (one place, read by the
    learners, the module spec and the connectors). Subclasses call
    ``_init_marl()`` in ``__init__`` and ``_validate_marl()`` in ``validate()``.
    """

    def _init_marl(self) -> None:
        self.agent_ids: list[Any] | None = None
        #: The env (``_env_key``) whose ``possible_agents`` ``agent_ids`` are known
        #: to match (read from it, or checked against it once by validate(), so
        #: validate() does not build the env again); None: not known yet.
        self.agent_ids_checked_for: str | None = None
        self.task_name: str | None = None
        self._task_env_config: dict[str, Any] = {}
        self._task_nonfinite: str = "raise"
        #: Process settings of the algorithm's own process (one torch thread, malloc
        #: thresholds): None = only inside a Ray actor, True / False = always /
        #: never (``rsp_rllib.algorithms.allocator.tune_process``).
        self.tune_process: bool | None = None
        #: Sample through the array-stepped vector envs (``rsp_rllib.envs.vector``):
        #: MAPPO's ``ArrayEnvRunner`` builds its episodes in bulk for every task, and
        #: both MAPPO and QMIX step the ``smax/*`` tasks as one JAX call for all
        #: envs. False: RLlib's own loop and ``SyncVectorMultiAgentEnv`` (sub-envs
        #: one by one; needed for user env-to-module / module-to-env connectors).
        self.array_env: bool = True
        #: Worker processes of the grf vector env per env runner (array path);
        #: None = the CPUs shared among the env runners (at most one per env), 0 =
        #: the envs in the runner's own process.
        self.env_workers: int | None = None
        self.multi_agent(policies={C.SHARED_MODULE_ID}, policy_mapping_fn=map_to_shared)

    #: Whether the env wrapper must provide the global state (centralized critic,
    #: mixer). Subclasses may turn it into a setting.
    def _needs_state(self) -> bool:
        return True

    def task(
        self,
        name: str,
        env_config: dict[str, Any] | None = None,
        *,
        nonfinite: str = "raise",
    ):
        """Train on a registered task ("family/task") or a "pkg.module:factory" path.

        Args:
            name: The task name or import path.
            env_config: Keyword arguments of the task's factory.
            nonfinite: NaN / inf in observations or rewards: "raise" (a clear error
                naming agent and step) or "clip" (opt-in; see ``RSPMultiAgentEnv``).
        """
        from rsp_rllib.envs import RSPMultiAgentEnv, resolve_env

        if nonfinite not in C.NONFINITE_MODES:
            raise ValueError(
                f"nonfinite must be one of {C.NONFINITE_MODES}, got {nonfinite!r}"
            )
        resolve_env(name)  # Raises a clear error for an unknown task now.
        self.task_name = name
        self._task_env_config = dict(env_config or {})
        self._task_nonfinite = nonfinite
        self.agent_ids = None
        self.agent_ids_checked_for = None
        self.environment(env=RSPMultiAgentEnv, env_config=self._wrapper_config())
        return self

    def _wrapper_config(self) -> dict[str, Any]:
        return {
            "env": self.task_name,
            "env_config": self._task_env_config,
            # "auto": env.state(), or the agents' concatenated observations for an
            # env without one (RSPMultiAgentEnv).
            "with_state": "auto" if self._needs_state() else False,
            "nonfinite": getattr(self, "_task_nonfinite", "raise"),
        }

    def rsp(
        self,
        *,
        enabled: bool = True,
        beta: float = NotProvided,
        gate: str = NotProvided,
        tau: float | str = NotProvided,
        gamma: float = NotProvided,
        share_trunk: bool = NotProvided,
        shared_agent_id: bool = NotProvided,
        tau_window: int = NotProvided,
        gate_hidden: list[int] = NotProvided,
        individual_hidden: int | list[int] | None = NotProvided,
        individual_trunk: str | None = NotProvided,
    ):
        """Revise the shared network with RSP (see ``RSPOptions`` for each option).

        ``enabled=False`` goes back to the plain shared network. The subclass
        provides ``sharing(mode)`` and the ``sharing_mode`` attribute.
        """
        if not enabled:
            return self.sharing("shared")
        self._rsp_update(
            beta=beta,
            gate=gate,
            tau=tau,
            gamma=gamma,
            share_trunk=share_trunk,
            shared_agent_id=shared_agent_id,
            tau_window=tau_window,
            gate_hidden=gate_hidden,
            individual_hidden=individual_hidden,
            individual_trunk=individual_trunk,
        )
        self.sharing_mode = "rsp"
        return self

    def _set_sharing(
        self,
        mode: Any,
        modes: tuple[str, ...],
        agent_id_onehot: Any,
        agent_ids: Any,
    ) -> None:
        """The part of ``sharing()`` common to every base algorithm: the mode (one
        of ``modes``; "rsp" keeps or creates the RSP options, any other drops them),
        the shared network's agent-ID one-hot and the agent order. NotProvided
        leaves a setting as it is."""
        if mode is not NotProvided:
            if mode not in modes:
                raise ValueError(
                    f"{type(self).__name__}: sharing mode must be one of {modes}, "
                    f"got {mode!r}"
                )
            if mode == "rsp" and self.rsp_options is None:
                self._rsp_update()
            if mode != "rsp":
                self._rsp_disable()
            self.sharing_mode = mode
        if agent_id_onehot is not NotProvided:
            self.agent_id_onehot = bool(agent_id_onehot)
        if agent_ids is not NotProvided:
            self.agent_ids = list(agent_ids)
            self.agent_ids_checked_for = None

    def _rsp_update(self, **given: Any) -> None:
        given = {k: v for k, v in given.items() if v is not NotProvided}
        options = (self.rsp_options or RSPOptions()).replace(**given)
        self.learner_config_dict[C.RSP_LEARNER_CONFIG_KEY] = options.to_dict()

    def _rsp_disable(self) -> None:
        self.learner_config_dict.pop(C.RSP_LEARNER_CONFIG_KEY, None)

    @property
    def rsp_options(self) -> RSPOptions | None:
        """The RSP options in force (None when RSP is off)."""
        return RSPOptions.from_algorithm_config(self)

    def build_env_to_module_connector(self, env=None, spaces=None, device=None):
        """RLlib's pipeline (the user's pieces, then RLlib's defaults) with
        ``AgentIndexConnector`` in front."""
        pipeline = super().build_env_to_module_connector(env, spaces, device)
        return prepend_pieces(pipeline, EnvToModuleFactory(self.get_agent_ids())())

    def get_agent_ids(self) -> list[Any]:
        """Ordered agent ids: given ones, else the env's ``possible_agents``."""
        if self.agent_ids is None:
            if self.env is None:
                raise ValueError("no env set: call .task(name) or .environment(env)")
            self.agent_ids = resolve_agent_ids(self)
            self.agent_ids_checked_for = self._env_key()
        return list(self.agent_ids)

    def _env_key(self) -> str:
        """Names the env and its config (to tell whether ``agent_ids`` came from
        the env as it is now)."""
        env = self.env
        name = env if isinstance(env, str) else getattr(env, "__qualname__", repr(env))
        return f"{getattr(env, '__module__', '')}.{name}|{self.env_config!r}"

    def _validate_marl(self) -> None:
        if set(self.policies) != {C.SHARED_MODULE_ID}:
            raise ValueError(
                f"{type(self).__name__} maps all agents to one module "
                f"{C.SHARED_MODULE_ID!r}; got policies {sorted(self.policies)}"
            )
        ids = self.get_agent_ids()
        if self.agent_ids_checked_for == self._env_key():
            return  # Known to match this very env: building it again proves nothing.
        env_ids = resolve_agent_ids(self)
        if set(env_ids) == set(ids) and len(env_ids) == len(ids):
            self.agent_ids_checked_for = self._env_key()  # Checked once is enough.
        else:
            raise ValueError(
                f"agent_ids {ids} (n_agents={len(ids)}) do not match the env's "
                f"possible_agents {env_ids} (n_agents={len(env_ids)})"
            )
