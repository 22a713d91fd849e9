import ast
import subprocess
import sys
from pathlib import Path

import pytest

import rsp_rllib


def test_every_exported_name_exists():
    missing = [n for n in rsp_rllib.__all__ if not hasattr(rsp_rllib, n)]
    assert missing == []
    assert {
        "MAPPOConfig",
        "QMIXConfig",
        "RSPPolicyModule",
        "RSPRecurrentQModule",
    } <= set(rsp_rllib.__all__)


def test_import_has_no_side_effects():
    """Importing the package starts no Ray and leaves torch's thread count alone."""
    code = (
        "import torch; n = torch.get_num_threads(); import ray, rsp_rllib; "
        "assert not ray.is_initialized(); assert torch.get_num_threads() == n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


# --- The package's import graph (every import statement, also inside functions) --

PACKAGE = Path(rsp_rllib.__file__).resolve().parent
HARNESS = "rsp_rllib.experiments"


def _modules() -> dict[str, Path]:
    out = {}
    for path in PACKAGE.rglob("*.py"):
        parts = ["rsp_rllib", *path.relative_to(PACKAGE).with_suffix("").parts]
        if parts[-1] == "__init__":
            parts.pop()
        out[".".join(parts)] = path
    return out


def _import_graph() -> dict[str, set[str]]:
    """Module -> the package modules its import statements name."""
    modules = _modules()

    def owner(name: str) -> str | None:
        while name and name not in modules:
            name = name.rpartition(".")[0]
        return name or None

    graph = {}
    for name, path in modules.items():
        deps = set()
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                deps |= {owner(a.name) for a in node.names}
            elif isinstance(node, ast.ImportFrom) and node.level == 0:
                for a in node.names:
                    full = f"{node.module}.{a.name}"
                    deps.add(full if full in modules else owner(node.module))
        graph[name] = deps - {None, name}
    return graph


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module."""
    index, low, stack, on_stack, found = {}, {}, [], set(), []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while not comp or comp[-1] != v:
                comp.append(stack.pop())
                on_stack.discard(comp[-1])
            if len(comp) > 1:
                found.append(sorted(comp))

    for v in graph:
        if v not in index:
            visit(v)
    return found


def test_graph_sees_imports_inside_functions():
    graph = _import_graph()
    # rsp_rllib.experiments.cli imports the sweep CLI only inside build_parser().
    assert "rsp_rllib.experiments.sweeps.cli" in graph["rsp_rllib.experiments.cli"]
    assert "rsp_rllib.constants" in graph["rsp_rllib.envs.wrappers"]
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [
        ["a", "b", "c"]
    ]


def test_no_import_cycle_in_the_package():
    assert _cycles(_import_graph()) == []


def test_the_library_never_imports_the_harness():
    offenders = {
        module: sorted(d for d in deps if d.startswith(HARNESS))
        for module, deps in _import_graph().items()
        if not module.startswith(HARNESS)
    }
    assert {m: d for m, d in offenders.items() if d} == {}


def test_report_modules_load_neither_torch_nor_ray():
    code = (
        "import sys; import rsp_rllib.experiments.report.sweep_report, "
        "rsp_rllib.experiments.report.reproduction, rsp_rllib.experiments.cli; "
        "heavy = sorted(m for m in ('torch', 'ray', 'jax') if m in sys.modules); "
        "assert not heavy, heavy"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_cli_help_loads_no_heavy_module():
    # `rsp-rllib --help` and each subcommand's --help build every parser.
    code = (
        "import sys; from rsp_rllib.experiments.cli import build_parser; "
        "build_parser(); "
        "heavy = sorted(m for m in ('torch', 'ray', 'jax', 'pandas', 'pyarrow') "
        "if m in sys.modules); assert not heavy, heavy"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_validate_builds_the_env_once(monkeypatch):
    """validate() checks agent ids against the env once; later calls (RLlib
    validates on every build and copy) build no env, until the env changes."""
    from rsp_rllib import MAPPOConfig, QMIXConfig
    from rsp_rllib.algorithms import marl_config

    built = []
    real = marl_config.resolve_agent_ids

    def counting(config):
        built.append(config.env_config.get("env"))
        return real(config)

    monkeypatch.setattr(marl_config, "resolve_agent_ids", counting)
    for cls in (MAPPOConfig, QMIXConfig):
        built.clear()
        config = cls().task("builtin/same_action")
        config.validate()
        config.validate()
        config.copy().validate()
        assert built == ["builtin/same_action"]
        config.task("builtin/distinct_roles").validate()
        assert built == ["builtin/same_action", "builtin/distinct_roles"]
        # Ids the user gives are checked against the env (once).
        given = cls().task("builtin/same_action").sharing(agent_ids=["agent_0"])
        with pytest.raises(ValueError, match="do not match the env's possible"):
            given.validate()


#: Longest harness function body (lines, docstring excluded): one job each.
MAX_HARNESS_FUNCTION_LINES = 70


def test_harness_functions_stay_short():
    """A harness function longer than this was doing several jobs (issue: one run
    path, no 167-line run functions); split it."""
    harness = Path(rsp_rllib.__file__).parent / "experiments"
    long = []
    for path in sorted(harness.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if not isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                continue
            first = node.body[0]
            doc = isinstance(first, ast.Expr) and isinstance(
                getattr(first, "value", None), ast.Constant
            )
            start = first.end_lineno + 1 if doc else first.lineno
            if node.end_lineno - start + 1 > MAX_HARNESS_FUNCTION_LINES:
                long.append(f"{path.relative_to(harness)}:{node.name}")
    assert long == []
