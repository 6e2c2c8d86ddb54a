"""The plugin's rooms and the one direction of flow between them (DESIGN: lower rooms never import higher ones, no
import circles), read from the source: every import statement of every module, at the top or inside a function."""
import ast
import os

from helpers import REPO

PLUGIN = os.path.join(REPO, "detic_memory")

# Lowest first. A module may import its own room and the rooms before it; the package's __init__ and the import-time
# patches (compat, which must import the model after installing detectron2's stand-in) sit above every room.
ROOMS = [
    ("detic_memory.io", "detic_memory.paths", "detic_memory.detectron2_stand_in"),
    ("detic_memory.geometry",),
    ("detic_memory.memory",),
    ("detic_memory.config", "detic_memory.cli"),
    ("detic_memory.evaluation",),
    ("detic_memory.data",),
    ("detic_memory.modeling",),
    ("detic_memory.vocabulary", "detic_memory.visualization"),
    ("detic_memory.maps",),
    ("detic_memory.runtime",),
    ("detic_memory.ros2",),
    ("detic_memory.engine",),
    ("detic_memory", "detic_memory.compat"),
]


def modules():
    """{dotted name: path} of every module of the plugin (a package by its __init__)."""
    found = {}
    for folder, _, files in os.walk(PLUGIN):
        for name in files:
            if name.endswith(".py"):
                path = os.path.join(folder, name)
                dotted = os.path.relpath(path, REPO)[:-3].replace(os.sep, ".")
                found[dotted[: -len(".__init__")] if dotted.endswith(".__init__") else dotted] = path
    return found


def imported(name, path, known):
    """The plugin's modules that ``name`` imports (a ``from package import submodule`` names the submodule)."""
    package = name.split(".") if path.endswith("__init__.py") else name.split(".")[:-1]
    out = set()
    for node in ast.walk(ast.parse(open(path).read())):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = ".".join(package[: len(package) - node.level + 1] + [node.module or ""]).strip(".") \
                if node.level else node.module
            targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in known else base for a in node.names]
        else:
            continue
        for target in targets:
            while target not in known and "." in target:
                target = target.rsplit(".", 1)[0]
            if target in known and target != name:
                out.add(target)
    return out


def graph():
    known = modules()
    return {name: imported(name, path, known) for name, path in known.items()}


def room(name):
    best = None
    for rank, members in enumerate(ROOMS):
        for member in members:
            if (name == member or name.startswith(member + ".")) and (best is None or len(member) > len(best[1])):
                best = (rank, member)
    return best


def cycles(edges):
    """The strongly connected components of more than one module (Tarjan's algorithm, iteratively)."""
    index, low, stack, on_stack, found, counter = {}, {}, [], set(), [], [0]
    for root in edges:
        if root in index:
            continue
        work = [(root, iter(sorted(edges[root])))]
        index[root] = low[root] = counter[0]
        counter[0] += 1
        stack.append(root)
        on_stack.add(root)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = counter[0]
                    counter[0] += 1
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(edges[child]))))
                elif child in on_stack:
                    low[node] = min(low[node], index[child])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[node])
            if low[node] == index[node]:
                component = []
                while True:
                    member = stack.pop()
                    on_stack.discard(member)
                    component.append(member)
                    if member == node:
                        break
                if len(component) > 1:
                    found.append(sorted(component))
    return found


def test_the_cycle_finder_finds_a_circle_and_nothing_else():
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert cycles({"a": {"b"}, "b": set(), "c": {"a", "b"}}) == []


def test_the_graph_sees_relative_function_level_and_submodule_imports():
    edges = graph()
    assert "detic_memory.geometry.camera" in edges["detic_memory.geometry"]  # from .camera import *
    assert "detic_memory.memory.grid" in edges["detic_memory.memory.base"]  # from .grid import ...
    assert "detic_memory.modeling.embodied_detector" in edges["detic_memory.compat"]  # inside a function


def test_every_module_has_a_room():
    assert [name for name in graph() if room(name) is None] == []


def test_no_import_circle_in_the_plugin():
    assert cycles(graph()) == []


def test_no_room_imports_a_higher_one():
    upward = [(name, target) for name, targets in graph().items() for target in targets
              if room(target)[0] > room(name)[0]]
    assert upward == []


def test_memory_and_geometry_import_no_detectron2():
    for name, path in modules().items():
        if room(name)[0] <= 2:  # io, geometry, memory
            tree = ast.parse(open(path).read())
            for node in ast.walk(tree):
                names = [a.name for a in node.names] if isinstance(node, ast.Import) else \
                    [node.module or ""] if isinstance(node, ast.ImportFrom) and not node.level else []
                assert not any(n.split(".")[0] == "detectron2" for n in names), name


def test_only_the_ros2_package_imports_rclpy():
    """``import detic_memory`` and every module but detic_memory.ros2's work without ROS 2."""
    for name, path in modules().items():
        tree = ast.parse(open(path).read())
        names = [a.name for node in ast.walk(tree) if isinstance(node, ast.Import) for a in node.names]
        names += [node.module or "" for node in ast.walk(tree) if isinstance(node, ast.ImportFrom) and not node.level]
        ros = [n for n in names if n.split(".")[0] in ("rclpy", "sensor_msgs", "nav_msgs", "std_msgs", "std_srvs",
                                                       "visualization_msgs", "geometry_msgs", "diagnostic_msgs")]
        if not name.startswith("detic_memory.ros2"):
            assert ros == [], name
