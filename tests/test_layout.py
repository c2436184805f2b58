"""The package reads downhill: folders by concept in a layer order, no import cycle (imports
inside functions included), small modules, and nothing imported from ``experiments/``."""

import ast
import pathlib

import excavator_jax

PACKAGE = pathlib.Path(excavator_jax.__file__).parent

#: The size a library module stays under (lines).
MAX_LINES = 500

#: The package's folders, lowest first: a module imports only from its own folder or lower ones.
LAYERS = ("core", "sim", "irl", "agents", "runs", "studies", "apps")

#: What an agent family may import of the other agents: the interface and the demonstrators'
#: scaffolding, never another family.
AGENT_SHARED = {"excavator_jax.agents.policy", "excavator_jax.agents.demonstrator"}


def _modules() -> dict[str, pathlib.Path]:
    out = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        parts = ("excavator_jax", *path.relative_to(PACKAGE).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


def _imported_names(path: pathlib.Path):
    """Every ``import`` and ``from ... import`` node of a file, anywhere in its body."""
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            yield node


def import_graph() -> dict[str, set[str]]:
    """Module -> the package modules it imports anywhere in its body (functions included)."""
    modules = _modules()
    graph = {}
    for name, path in modules.items():
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        deps = set()
        for node in _imported_names(path):
            if isinstance(node, ast.Import):
                targets = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    root = package.split(".")[: len(package.split(".")) - node.level + 1]
                    base = ".".join([*root, *([node.module] if node.module else [])])
                targets = [f"{base}.{alias.name}" for alias in node.names] + [base]
            else:
                continue
            for target in targets:
                # ``from pkg import sub`` names the submodule; ``from mod import name`` the module.
                while target and target not in modules:
                    target = target.rpartition(".")[0]
                if target and target != name and target != "excavator_jax":
                    deps.add(target)
        graph[name] = deps
    return graph


def _find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(node):
        state[node] = 1
        stack.append(node)
        for dep in sorted(graph[node]):
            if state.get(dep) == 1:
                return stack[stack.index(dep) :] + [dep]
            if dep not in state:
                found = visit(dep)
                if found:
                    return found
        state[node] = 2
        stack.pop()
        return None

    for node in sorted(graph):
        if node not in state:
            found = visit(node)
            if found:
                return found
    return None


def test_the_import_graph_has_no_cycle():
    cycle = _find_cycle(import_graph())
    assert cycle is None, " -> ".join(cycle)


def test_the_cycle_finder_finds_a_cycle():
    assert _find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert _find_cycle({"a": {"b"}, "b": set()}) is None


def layer_of(module: str) -> int | None:
    """The index in :data:`LAYERS` of a module's folder; None for the package's own files."""
    parts = module.split(".")
    return LAYERS.index(parts[1]) if len(parts) > 1 and parts[1] in LAYERS else None


def upward_imports(graph: dict[str, set[str]]) -> list[str]:
    """Every import of a higher folder, as ``"importer -> imported"``."""
    return sorted(
        f"{name} -> {dep}"
        for name, deps in graph.items()
        for dep in deps
        if layer_of(name) is not None and (layer_of(dep) or 0) > layer_of(name)
    )


def test_every_module_lives_in_a_folder_of_the_layers():
    loose = [n for n in _modules() if n.count(".") == 1 and n.split(".")[1] not in LAYERS]
    assert loose == ["excavator_jax.__main__"], loose


def test_no_module_imports_a_higher_folder():
    assert not upward_imports(import_graph())


def test_the_layer_check_finds_an_upward_import():
    graph = {"excavator_jax.sim.env": {"excavator_jax.runs.pool", "excavator_jax.core.errors"}}
    assert upward_imports(graph) == ["excavator_jax.sim.env -> excavator_jax.runs.pool"]


def test_no_agent_family_imports_another():
    crossing = {
        f"{name} -> {dep}"
        for name, deps in import_graph().items()
        if name.startswith("excavator_jax.agents.") and name not in AGENT_SHARED
        for dep in deps
        if dep.startswith("excavator_jax.agents.")
        and dep not in AGENT_SHARED
        and dep.split(".")[2] != name.split(".")[2]  # bc's own modules import each other
    }
    assert not crossing, crossing


def test_the_generic_runs_know_the_policy_interface_and_no_agent():
    """Evaluation, demonstration sets and the pool run any ``Policy``: they import the interface
    (and the demonstrators' scaffolding), never an agent family."""
    graph = import_graph()
    generic = ("evaluation", "demos", "pool", "rollout")
    agents = {
        f"excavator_jax.runs.{name}": {
            d for d in graph[f"excavator_jax.runs.{name}"] if d.startswith("excavator_jax.agents.")
        }
        for name in generic
    }
    assert all(deps <= AGENT_SHARED for deps in agents.values()), agents


def test_the_registry_is_imported_only_by_the_studies_and_the_applications():
    graph = import_graph()
    importers = {name for name, deps in graph.items() if "excavator_jax.runs.registry" in deps}
    assert importers and all(layer_of(n) >= LAYERS.index("studies") for n in importers), importers


def _reaches_experiments(path: pathlib.Path) -> bool:
    """An import of ``experiments``, or a call given its name (``import_module``, a path)."""
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            names = [node.module or ""]
        elif isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.Call):
            names = [a.value for a in node.args if isinstance(a, ast.Constant)]
        else:
            continue
        if any(
            isinstance(n, str) and n.split(".")[0].split("/")[0] == "experiments" for n in names
        ):
            return True
    return False


def test_nothing_in_the_package_imports_the_experiments():
    found = [name for name, path in _modules().items() if _reaches_experiments(path)]
    assert not found, found


def test_no_module_is_longer_than_the_limit():
    long = {
        name: n
        for name, path in _modules().items()
        if (n := len(path.read_text().splitlines())) > MAX_LINES
    }
    assert not long, long
