"""Registry of named PettingZoo tasks and resolution of import-path factories.

A task is named ``"family/task"`` (e.g. ``"builtin/same_action"``) and described by
a :class:`TaskSpec` whose ``factory`` maps an ``env_config`` dict to a PettingZoo
``ParallelEnv``. Anywhere a task name is accepted, an import path
``"package.module:factory"`` to such a factory works too (see :func:`resolve_env`).

Importing this module registers the built-in specs only; no env is constructed and
optional packages (``mpe2``) are imported inside their factories.
"""

from __future__ import annotations

import functools
import importlib
import inspect
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from pettingzoo import ParallelEnv

from rsp_rllib.envs import football, mpe, mpe_jax, smax
from rsp_rllib.envs.builtin import DistinctRolesEnv, SameActionEnv

__all__ = [
    "EnvFactory",
    "TaskSpec",
    "UnknownTaskError",
    "get_task",
    "ideal_values",
    "list_tasks",
    "make_parallel_env",
    "register_task",
    "resolve_env",
]

#: A callable mapping an ``env_config`` dict to a PettingZoo ``ParallelEnv``.
EnvFactory = Callable[[dict[str, Any]], ParallelEnv]

_IMPORT_PATH_HINT = (
    "A PettingZoo ParallelEnv factory can also be passed as an import path "
    "'package.module:factory' (a callable taking the env_config dict, or a "
    "ParallelEnv subclass constructed with **env_config)."
)


class UnknownTaskError(ValueError):
    """Raised for a task name that is neither registered nor an import path."""


@dataclass(frozen=True)
class TaskSpec:
    """Description of one registered task.

    Attributes:
        name: ``"family/task"``, e.g. ``"builtin/same_action"``.
        description: One line saying what the task tests.
        factory: ``env_config dict -> pettingzoo.ParallelEnv``.
        n_agents: Number of agents with the default ``env_config``.
        has_state: Whether ``env.state()`` (global state) is implemented.
        has_action_mask: Whether observations carry an action mask.
        has_win: Whether the task reports ``INFO_WON_KEY`` in its infos.
        ideal_return: Per-agent episode return of an ideal policy with the default
            ``env_config``, or ``None`` if unknown.
        ideal_rsa: RSA of an ideal policy as a formula string (``"1"``,
            ``"1/n"``), or ``None`` if unknown.
        extra: Name of the pip extra the task needs (``""`` for core deps).
    """

    name: str
    description: str
    factory: EnvFactory
    n_agents: int
    has_state: bool = True
    has_action_mask: bool = False
    has_win: bool = False
    ideal_return: float | None = None
    ideal_rsa: str | None = None
    extra: str = ""

    @property
    def family(self) -> str:
        """The part of ``name`` before the ``"/"``, e.g. ``"builtin"``."""
        return self.name.split("/", 1)[0]


_REGISTRY: dict[str, TaskSpec] = {}


def register_task(spec: TaskSpec) -> None:
    """Adds a task to the registry.

    Args:
        spec: The task's description.

    Raises:
        ValueError: If ``spec.name`` is not ``"family/task"`` (exactly one ``"/"``
            with non-empty parts) or is already registered.
    """
    parts = spec.name.split("/")
    if len(parts) != 2 or not all(parts):
        raise ValueError(
            f"Task name {spec.name!r} is invalid: expected 'family/task' with "
            "exactly one '/'."
        )
    if spec.name in _REGISTRY:
        raise ValueError(f"Task {spec.name!r} is already registered.")
    _REGISTRY[spec.name] = spec


def get_task(name: str) -> TaskSpec:
    """Looks a registered task up by name.

    Args:
        name: ``"family/task"``.

    Returns:
        The task's spec.

    Raises:
        UnknownTaskError: If ``name`` is not registered; the message lists the
            registered names and mentions the import-path alternative.
    """
    try:
        return _REGISTRY[name]
    except KeyError:
        raise UnknownTaskError(_unknown_message(name)) from None


def list_tasks() -> list[TaskSpec]:
    """Returns every registered task's spec, sorted by name."""
    return [_REGISTRY[name] for name in sorted(_REGISTRY)]


def _unknown_message(name: object) -> str:
    """Builds the message of :class:`UnknownTaskError` for ``name``."""
    names = ", ".join(sorted(_REGISTRY)) or "(none)"
    return f"Unknown task {name!r}. Registered tasks: {names}. {_IMPORT_PATH_HINT}"


def _checked(name: str, factory: Callable[..., Any]) -> EnvFactory:
    """Wraps ``factory`` so that it must return a PettingZoo ``ParallelEnv``.

    Args:
        name: The task name or import path (for error messages).
        factory: The callable to wrap (taking the env_config dict).

    Returns:
        A factory with the same signature that type-checks its result.
    """

    @functools.wraps(factory)
    def make(env_config: dict[str, Any]) -> ParallelEnv:
        env = factory(env_config)
        if not isinstance(env, ParallelEnv):
            raise TypeError(
                f"The factory of {name!r} must return a pettingzoo.ParallelEnv, but "
                f"it returned {env!r} of type {type(env).__qualname__}. (For an AEC "
                "env, wrap it with pettingzoo.utils.conversions.aec_to_parallel.)"
            )
        return env

    return make


def _class_factory(cls: type[ParallelEnv]) -> EnvFactory:
    """Returns a factory constructing ``cls(**env_config)``, checking the keys.

    Args:
        cls: A ParallelEnv subclass whose constructor takes keyword arguments.

    Returns:
        ``env_config -> cls(**env_config)``; unknown keys raise a ValueError that
        names them and lists the accepted ones.
    """
    params = inspect.signature(cls.__init__).parameters.values()
    return _keyword_factory(cls, params, cls.__qualname__)


def _keyword_factory(fn: Callable[..., Any], params: Any, label: str) -> EnvFactory:
    """``env_config -> fn(**env_config)``; with no ``**kwargs`` in ``params``,
    unknown keys raise a ValueError naming them and the accepted ones."""
    takes_any = any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params)
    accepted = sorted(
        p.name
        for p in params
        if p.kind in (p.KEYWORD_ONLY, p.POSITIONAL_OR_KEYWORD) and p.name != "self"
    )

    def make(env_config: dict[str, Any]) -> ParallelEnv:
        if not takes_any:
            unknown = sorted(set(env_config) - set(accepted), key=str)
            if unknown:
                raise ValueError(
                    f"Unknown env_config key(s) {unknown} for {label}; "
                    f"accepted keys: {accepted}."
                )
        return fn(**env_config)

    make.__name__ = make.__qualname__ = getattr(fn, "__name__", "factory")
    make.__doc__ = f"Calls ``{label}(**env_config)``."
    return make


def _import_factory(path: str) -> EnvFactory:
    """Imports ``"package.module:factory"``.

    Args:
        path: The import path.

    Returns:
        The factory (a ParallelEnv subclass is turned into ``cls(**env_config)``).

    Raises:
        ValueError: If the path is malformed, the module cannot be imported, or it
            has no such attribute.
        TypeError: If the attribute is not callable.
    """
    module_name, _, attr = path.partition(":")
    if not module_name or not attr or ":" in attr:
        raise ValueError(
            f"Import path {path!r} is malformed: expected 'package.module:factory'."
        )
    try:
        module = importlib.import_module(module_name)
    except ImportError as err:
        raise ValueError(
            f"Cannot import module {module_name!r} of env import path {path!r}: {err}"
        ) from err
    obj: Any = module
    try:
        for part in attr.split("."):
            obj = getattr(obj, part)
    except AttributeError:
        raise ValueError(
            f"Module {module_name!r} has no attribute {attr!r} (from env import "
            f"path {path!r})."
        ) from None
    if isinstance(obj, type) and issubclass(obj, ParallelEnv):
        return _class_factory(obj)
    if not callable(obj):
        raise TypeError(
            f"{path!r} resolves to {obj!r}, which is not callable; expected a "
            "ParallelEnv class or a factory (keyword arguments, PettingZoo's "
            "convention, or RLlib's env_config dict)."
        )
    return _function_factory(path, obj)


#: Parameter names that mark an RLlib-style factory ``f(env_config)``.
_CONFIG_PARAM_NAMES = ("env_config", "config")


def _function_factory(path: str, fn: Callable[..., Any]) -> EnvFactory:
    """A factory of ``env_config`` for a function found by import path.

    Two conventions are accepted, told apart by the signature:

    * RLlib's ``f(env_config)``: one positional parameter named ``env_config`` or
      ``config``, or exactly one required positional parameter; called with the
      dict.
    * PettingZoo's keyword factories (``mpe2.simple_spread_v3.parallel_env(N=3,
      ...)``, often ``f(**kwargs)``): everything else; called as ``f(**env_config)``,
      unknown keys named when the signature lists its parameters.
    """
    try:
        params = list(inspect.signature(fn).parameters.values())
    except (TypeError, ValueError):  # No signature (a builtin): RLlib's style.
        return fn
    positional = [
        p for p in params if p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD)
    ]
    required = [p for p in positional if p.default is p.empty]
    named = len(positional) >= 1 and positional[0].name in _CONFIG_PARAM_NAMES
    if named or (len(positional) == 1 and len(required) == 1):
        return fn
    if required:
        raise TypeError(
            f"{path!r} needs positional argument(s) {[p.name for p in required]}; "
            "an env factory takes keyword arguments (from env_config) or one "
            "env_config dict."
        )
    return _keyword_factory(fn, params, repr(path))


def resolve_env(name_or_path: str) -> tuple[str, EnvFactory]:
    """Finds the factory of a registered task name or an import path.

    Args:
        name_or_path: A registered ``"family/task"`` name, or
            ``"package.module:factory"`` where ``factory`` is a ParallelEnv
            subclass or a function taking keyword arguments (both called with
            ``**env_config``) or RLlib's single env_config dict (see
            ``_function_factory``).

    Returns:
        ``(task_name, factory)``: the registered name or the import path as given,
        and a factory whose result is checked to be a ``pettingzoo.ParallelEnv``
        (``TypeError`` naming what was returned otherwise).

    Raises:
        UnknownTaskError: (a ValueError) if the string is neither a registered name
            nor an import path.
        ValueError: If an import path's module or attribute is missing.
        TypeError: If ``name_or_path`` is not a string or the attribute is not
            callable.
    """
    if not isinstance(name_or_path, str):
        raise TypeError(
            f"Expected a task name or import path string, got {name_or_path!r}."
        )
    spec = _REGISTRY.get(name_or_path)
    if spec is not None:
        return name_or_path, _checked(name_or_path, spec.factory)
    if ":" in name_or_path:
        return name_or_path, _checked(name_or_path, _import_factory(name_or_path))
    raise UnknownTaskError(_unknown_message(name_or_path))


def make_parallel_env(
    name_or_path: str, env_config: dict[str, Any] | None = None
) -> ParallelEnv:
    """Builds a PettingZoo ``ParallelEnv`` from a task name or import path.

    Args:
        name_or_path: See :func:`resolve_env`.
        env_config: Passed to the factory; ``None`` means ``{}``.

    Returns:
        The env (not reset).
    """
    _, factory = resolve_env(name_or_path)
    return factory(dict(env_config or {}))


# ---------------------------------------------------------------------------
# Built-in tasks.
# ---------------------------------------------------------------------------
register_task(
    TaskSpec(
        name="builtin/same_action",
        description=(
            "Homogeneous cue game: all agents must play the cue despite private "
            "distractors (sharing helps)."
        ),
        factory=_class_factory(SameActionEnv),
        n_agents=3,
        has_state=True,
        has_action_mask=False,
        has_win=False,
        ideal_return=25.0,
        ideal_rsa="1",
    )
)
register_task(
    TaskSpec(
        name="builtin/distinct_roles",
        description=(
            "Diversity cue game: agents with near-identical observations must each "
            "play a different action."
        ),
        factory=_class_factory(DistinctRolesEnv),
        n_agents=3,
        has_state=True,
        has_action_mask=False,
        has_win=False,
        ideal_return=25.0,
        ideal_rsa="1/n",
    )
)
register_task(
    TaskSpec(
        name="mpe/simple_spread",
        description=(
            "MPE simple_spread_v3 (mpe2): N agents cover N landmarks, discrete actions."
        ),
        factory=mpe.simple_spread,
        n_agents=3,
        has_state=True,
        has_action_mask=False,
        has_win=False,
        ideal_return=None,
        ideal_rsa=None,
        extra="",
    )
)

register_task(
    TaskSpec(
        name="mpe/simple_spread_jax",
        description=(
            "mpe/simple_spread stepped by jaxmarl (smax extra): the same physics, "
            "observations and rewards, one vectorized JAX call per step."
        ),
        factory=mpe_jax.simple_spread_jax,
        n_agents=3,
        has_state=True,
        has_action_mask=False,
        has_win=False,
        ideal_return=None,
        ideal_rsa=None,
        extra=smax.SMAX_EXTRA,
    )
)

# Google Research Football academy scenarios (the `football` extra; gfootball is
# imported when a task is built, and its absence raises FootballMissingError naming
# the extra and `make football`).
_GRF_DESCRIPTIONS = {
    "academy_3_vs_1_with_keeper": (
        "GRF: 3 attackers vs 1 defender + keeper from the edge of the box; win = score."
    ),
    "academy_counterattack_hard": (
        "GRF: 4 vs 2 counter-attack with keeper; win = score."
    ),
    "academy_pass_and_shoot_with_keeper": (
        "GRF: 2 attackers (one marked) vs 1 defender + keeper; win = score."
    ),
    "academy_counterattack_easy": (
        "GRF: 4 vs 1 counter-attack with keeper; win = score."
    ),
}
for _scenario, _n_agents in football.GRF_SCENARIOS.items():
    register_task(
        TaskSpec(
            name=f"grf/{_scenario}",
            description=_GRF_DESCRIPTIONS[_scenario],
            factory=football.football_factory(_scenario),
            n_agents=_n_agents,
            has_state=True,
            has_action_mask=False,
            has_win=True,
            ideal_return=1.0,
            ideal_rsa=None,
            extra=football.FOOTBALL_EXTRA,
        )
    )

# SMAX battles from jaxmarl (the `smax` extra; jaxmarl is imported when a task is
# built, and its absence raises SMAXMissingError naming the extra).
_SMAX_DESCRIPTIONS = {
    "3m": "SMAX (jaxmarl) 3 marines vs 3 marines, heuristic enemy; win = enemy dead.",
    "2s3z": (
        "SMAX (jaxmarl) 2 stalkers + 3 zealots vs the same, heuristic enemy; win = "
        "enemy dead."
    ),
    "smacv2_5_units": (
        "SMAX (jaxmarl) SMACv2-style 5 vs 5, random unit types and start positions, "
        "heuristic enemy; win = enemy dead."
    ),
    "smacv2_10_units": (
        "SMAX (jaxmarl) SMACv2-style 10 vs 10, random unit types and start "
        "positions, heuristic enemy; win = enemy dead."
    ),
}
for _scenario, _n_agents in smax.SMAX_SCENARIOS.items():
    register_task(
        TaskSpec(
            name=f"smax/{_scenario}",
            description=_SMAX_DESCRIPTIONS[_scenario],
            factory=smax.smax_factory(_scenario),
            n_agents=_n_agents,
            has_state=True,
            has_action_mask=True,
            has_win=True,
            ideal_return=None,
            ideal_rsa=None,
            extra=smax.SMAX_EXTRA,
        )
    )


def ideal_values(task: str) -> dict[str, float]:
    """A task's ideal values as numbers: ``{"return": ..., "rsa": ...}`` (the ones
    it declares; empty for an import path or an unknown name)."""
    try:
        spec = get_task(task)
    except (KeyError, ValueError):
        return {}
    out: dict[str, float] = {}
    if spec.ideal_return is not None:
        out["return"] = float(spec.ideal_return)
    if spec.ideal_rsa is not None:
        out["rsa"] = {"1": 1.0, "1/n": 1.0 / spec.n_agents}.get(
            spec.ideal_rsa, float("nan")
        )
    return out
