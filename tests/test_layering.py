"""Dependencies point one way: no import cycles, the subpackages of torchrl_pp import only those below them,
the simulator imports no policy-side code, and no module reads another's private names. Read from the source
with ``ast``; nothing is imported."""
import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = {"torchrl_pp": ROOT / "torchrl_pp", "torchrl_pp.envs": ROOT / "envs", "torchrl_pp.recipes": ROOT / "recipes"}
# what the simulator may read of the learning side's package: conventions and image measures that a real
# cell's software would share, none of the nets, the policy, the samples or the training
NEUTRAL = {"torchrl_pp", "torchrl_pp.keys", "torchrl_pp.geometry", "torchrl_pp.errors", "torchrl_pp.silhouette",
           "torchrl_pp.placement_error"}
# The subpackages of torchrl_pp by role, lowest first. A module imports the neutral modules, its own subpackage
# and the subpackages before its own, never one after it (lazy imports in functions included), so the roles
# depend on each other one way: the recipes and profiles on nothing, the nets on the profiles (a model file
# carries one), the data on the nets, the loss on the data, the policy on the nets, the evaluation on the policy
# and the pictures, the training on all of those, the command line on everything.
LAYERS = ("config", "nets", "data", "objectives", "policy", "record", "eval", "training", "cli")
# the subpackages that may drive the simulator (torchrl_pp.envs); the others also serve a real cell's software
SIMULATOR_USERS = {"eval", "training", "cli"}


def modules() -> dict[str, Path]:
    out = {}
    for pkg, folder in PACKAGES.items():
        for path in folder.rglob("*.py"):
            rel = path.relative_to(folder).with_suffix("")
            parts = [p for p in rel.parts if p != "__init__"]
            name = ".".join([pkg, *parts]) if parts else pkg
            if pkg == "torchrl_pp" and rel.parts and rel.parts[0] in ("envs", "recipes"):
                continue  # links of an installed layout, if any
            out[name] = path
    return out


MODULES = modules()


def imports(name: str, path: Path):
    """``(imported module, names, line)`` for every import of a torchrl_pp module, lazy ones included."""
    tree = ast.parse(path.read_text())
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                if a.name.startswith("torchrl_pp"):
                    found.append((a.name, [], node.lineno))
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            if not mod.startswith("torchrl_pp"):
                continue
            names = [a.name for a in node.names]
            subs = [f"{mod}.{n}" for n in names if f"{mod}.{n}" in MODULES]
            if subs and len(subs) == len(names):  # `from torchrl_pp import keys`
                found.extend((s, [], node.lineno) for s in subs)
            else:
                found.append((mod, names, node.lineno))
    return found


def graph():
    return {name: {m for m, _, _ in imports(name, path) if m in MODULES and m != name}
            for name, path in MODULES.items()}


def test_there_are_no_import_cycles():
    g = graph()
    seen, stack, cycles = set(), [], []

    def visit(n):
        if n in stack:
            cycles.append(stack[stack.index(n):] + [n])
            return
        if n in seen:
            return
        seen.add(n)
        stack.append(n)
        for m in sorted(g[n]):
            visit(m)
        stack.pop()

    for n in sorted(g):
        visit(n)
    assert not cycles, "import cycles: " + "; ".join(" -> ".join(c) for c in cycles)


def test_the_simulator_imports_no_policy_side_code():
    bad = []
    for name, path in MODULES.items():
        if not name.startswith("torchrl_pp.envs"):
            continue
        for mod, _, line in imports(name, path):
            if not mod.startswith("torchrl_pp.envs") and mod not in NEUTRAL:
                bad.append(f"{path.relative_to(ROOT)}:{line} imports {mod}")
    assert not bad, "\n".join(bad)


def test_no_module_imports_another_modules_private_names():
    bad = []
    for name, path in MODULES.items():
        for mod, names, line in imports(name, path):
            for n in names:
                if n.startswith("_") and not n.startswith("__"):
                    bad.append(f"{path.relative_to(ROOT)}:{line} imports {mod}.{n}")
        # `import torchrl_pp.geometry as geo` then `geo._sample(...)`
        tree = ast.parse(path.read_text())
        aliases = {}
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("torchrl_pp"):
                for a in node.names:
                    if f"{node.module}.{a.name}" in MODULES:
                        aliases[a.asname or a.name] = f"{node.module}.{a.name}"
            elif isinstance(node, ast.Import):
                for a in node.names:
                    if a.name in MODULES and a.asname:
                        aliases[a.asname] = a.name
        for node in ast.walk(tree):
            if (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id in aliases
                    and node.attr.startswith("_") and not node.attr.startswith("__")):
                bad.append(f"{path.relative_to(ROOT)}:{node.lineno} reads {aliases[node.value.id]}.{node.attr}")
    assert not bad, "\n".join(bad)


def layer(name: str) -> str | None:
    """The subpackage of :data:`LAYERS` a module belongs to (``torchrl_pp.nets.networks``: ``nets``), else None."""
    parts = name.split(".")
    return parts[1] if len(parts) > 1 and parts[0] == "torchrl_pp" and parts[1] in LAYERS else None


def test_subpackages_import_only_those_below_them():
    bad = []
    for name, path in MODULES.items():
        own = layer(name)
        if own is None:
            continue
        for mod, _, line in imports(name, path):
            other = layer(mod)
            if other is not None and LAYERS.index(other) > LAYERS.index(own):
                bad.append(f"{path.relative_to(ROOT)}:{line} ({own}) imports {mod} ({other}, above it)")
            if mod.startswith("torchrl_pp.envs") and own not in SIMULATOR_USERS:
                bad.append(f"{path.relative_to(ROOT)}:{line} ({own}) imports the simulator ({mod})")
    assert not bad, "\n".join(bad)


def test_the_top_level_holds_only_the_neutral_modules_and_the_subpackages_are_layered():
    folder = PACKAGES["torchrl_pp"]
    top = {f"torchrl_pp.{p.stem}" for p in folder.glob("*.py") if p.stem not in ("__init__", "__main__")}
    assert top == NEUTRAL - {"torchrl_pp"}, "a module of a role goes into its subpackage: " + ", ".join(sorted(top ^ (NEUTRAL - {"torchrl_pp"})))
    subpackages = {p.parent.name for p in folder.glob("*/__init__.py")} - {"envs", "recipes"}
    assert subpackages == set(LAYERS), "name every subpackage in LAYERS, in its place: " + ", ".join(sorted(subpackages ^ set(LAYERS)))


def test_the_check_sees_the_layout():
    """The checks above read real modules: the package, the simulator and their imports."""
    assert {"torchrl_pp.data.samples", "torchrl_pp.envs.pick_place_env", "torchrl_pp.training.trainer"} <= set(MODULES)
    assert "torchrl_pp.geometry" in graph()["torchrl_pp.envs.pick_place_env"]
    assert "torchrl_pp.nets.folding" in graph()["torchrl_pp.policy.inference"]
    assert layer("torchrl_pp.training.trainer") == "training" and layer("torchrl_pp.keys") is None
