"""The package's shape: every module says what it is for, imports point one way (no cycles, none
hidden inside functions), and no module reaches for another's private names."""
import ast
import os

import pytest

PACKAGE = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "td3fg_jax")


def modules() -> dict:
    found = {}
    for root, _, files in os.walk(PACKAGE):
        for name in files:
            if name.endswith(".py"):
                path = os.path.join(root, name)
                dotted = os.path.relpath(path[:-3], os.path.dirname(PACKAGE)).replace(os.sep, ".")
                found[dotted.removesuffix(".__init__")] = ast.parse(open(path).read(), path)
    return found


def imported_modules(node, known) -> list[str]:
    """The td3fg_jax modules an import statement names."""
    if isinstance(node, ast.Import):
        return [a.name for a in node.names if a.name in known]
    if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("td3fg_jax"):
        subs = [f"{node.module}.{a.name}" for a in node.names if f"{node.module}.{a.name}" in known]
        return subs or [node.module]
    return []


def test_every_module_says_what_it_is_for():
    for name, tree in modules().items():
        assert ast.get_docstring(tree), f"{name} has no docstring"


def module_level_nodes(tree):
    """Every node that runs when the module is imported or run: the body, and what sits under its
    top-level if/try/with blocks (an `if __name__ == "__main__":` import included), not function bodies."""
    pending = list(tree.body)
    while pending:
        node = pending.pop()
        yield node
        if not isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda, ast.ClassDef)):
            pending.extend(ast.iter_child_nodes(node))


def test_imports_form_no_cycle_and_none_hides_in_a_function():
    found = modules()
    graph = {}
    for name, tree in found.items():
        graph[name] = {dep for node in module_level_nodes(tree) for dep in imported_modules(node, found)} - {name}
        for function in (n for n in ast.walk(tree) if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef))):
            for node in ast.walk(function):
                inner = imported_modules(node, found)
                # the package's own lazy API (import td3fg_jax stays light) is the one allowed case
                assert not inner or name == "td3fg_jax", f"{name}.{function.name} imports {inner} inside a function"
    visiting, done = set(), set()

    def visit(name, path):
        if name in done:
            return
        assert name not in visiting, "import cycle: " + " -> ".join(path)
        visiting.add(name)
        for dep in sorted(graph.get(name, ())):
            visit(dep, [*path, dep])
        visiting.discard(name)
        done.add(name)

    for name in graph:
        visit(name, [name])


# The package's layers, lowest first: each imports only from its own layer and the ones below it.
LAYERS = ("core", "settings", "storage", "data", "training", "commands")


def layer_of(module: str) -> str:
    parts = module.split(".")
    if len(parts) > 1 and parts[1] in ("core", "storage", "data", "training"):
        return parts[1]
    if len(parts) > 1 and parts[1] in ("config", "parser"):
        return "settings"
    return "commands"  # run, sweep, report, render, policy, cli, make_demos and the package's own API


def test_each_layer_imports_only_from_the_layers_below_it_and_the_core_from_nothing_else():
    found = modules()
    assert {layer_of(name) for name in found} == set(LAYERS)
    for name, tree in found.items():
        for node in ast.walk(tree):
            for dep in imported_modules(node, found):
                assert LAYERS.index(layer_of(dep)) <= LAYERS.index(layer_of(name)), \
                    f"{name} ({layer_of(name)}) imports {dep} ({layer_of(dep)}), a layer above it"


def test_no_function_takes_more_than_six_parameters():
    """Long argument lists are state in disguise: a run's pieces travel in small dataclasses
    (training.context.RunContext, core.program's inputs), not as positional lists."""
    for name, tree in modules().items():
        for node in ast.walk(tree):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                a = node.args
                count = len(a.posonlyargs) + len(a.args) + len(a.kwonlyargs) + bool(a.vararg) + bool(a.kwarg)
                count -= bool(a.args) and a.args[0].arg in ("self", "cls")
                assert count <= 6, f"{name}.{node.name} takes {count} parameters"


def test_no_module_uses_another_modules_private_names():
    found = modules()
    for name, tree in found.items():
        aliases = set()
        for node in tree.body:
            if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("td3fg_jax"):
                for alias in node.names:
                    assert not alias.name.startswith("_"), f"{name} imports private {node.module}.{alias.name}"
                    if f"{node.module}.{alias.name}" in found:
                        aliases.add(alias.asname or alias.name)
        for node in ast.walk(tree):
            if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id in aliases:
                private = node.attr.startswith("_") and not node.attr.startswith("__")
                assert not private, f"{name} uses private {node.value.id}.{node.attr}"


# Documented public API despite the underscore (os._exit: leave without running exit handlers).
PUBLIC_STDLIB_NAMES_WITH_AN_UNDERSCORE = {"os._exit"}


def test_no_module_reaches_into_another_objects_private_attributes():
    """`env._env` and the like: an object's private attributes are read by its own methods only
    (self/cls); what others need gets a public name (envs' physics_env)."""
    for name, tree in modules().items():
        for node in ast.walk(tree):
            if isinstance(node, ast.Attribute) and node.attr.startswith("_") and not node.attr.startswith("__"):
                owner = node.value.id if isinstance(node.value, ast.Name) else None
                if ast.unparse(node) in PUBLIC_STDLIB_NAMES_WITH_AN_UNDERSCORE:
                    continue
                assert owner in ("self", "cls"), f"{name}:{node.lineno} reads {ast.unparse(node)}"
            if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and \
                    node.func.id in ("hasattr", "getattr", "setattr") and len(node.args) > 1:
                attribute = node.args[1]
                if isinstance(attribute, ast.Constant) and str(attribute.value).startswith("_") and \
                        not str(attribute.value).startswith("__"):
                    assert ast.unparse(node.args[0]) in ("self", "cls"), f"{name}:{node.lineno} {ast.unparse(node)}"


@pytest.mark.parametrize("module", ["td3fg_jax.training.trainer", "td3fg_jax.data.demos", "td3fg_jax.config"])
def test_the_hub_modules_stay_small_and_config_reads_no_files(module):
    tree = modules()[module]
    if module == "td3fg_jax.training.trainer":  # the impure outer loop: the jitted maths lives in program, agent, losses
        attributes = {n.attr for n in ast.walk(tree) if isinstance(n, ast.Attribute)}
        assert not attributes & {"grad", "value_and_grad", "scan", "fori_loop", "while_loop"}
    calls = {n.func.id for n in ast.walk(tree) if isinstance(n, ast.Call) and isinstance(n.func, ast.Name)}
    if module == "td3fg_jax.config":
        assert "open" not in calls
    if module == "td3fg_jax.data.demos":  # the format only: the rollouts live in data.rollouts
        names = {n.name for n in tree.body if isinstance(n, ast.FunctionDef)}
        assert not names & {"rollout", "random_policy"}


@pytest.mark.parametrize("module", ["td3fg_jax.core.agent", "td3fg_jax.core.losses"])
def test_the_maths_takes_few_arguments(module):
    """The update's maths lives in small methods of one object (agent.Algorithm, losses.Losses) that
    hold the static choices and apply functions, not in long positional signatures: at most six
    parameters, self included."""
    for node in ast.walk(modules()[module]):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            arguments = node.args
            count = len(arguments.posonlyargs) + len(arguments.args) + len(arguments.kwonlyargs)
            assert count <= 6, f"{module}.{node.name} takes {count} parameters"
