"""The package's import graph from its source (ast, nothing imported) and the layering rules.

Every import counts, function-local ones included: hiding an import in a function does not
change which layer a module depends on. Importing `a.b.c` also runs the top level of the
packages `a` and `a.b`, so those packages' top-level imports are followed too (their
functions' imports are not: they run only when called).
"""

from __future__ import annotations

import ast
from pathlib import Path

# Modules (and packages, with everything under them) that must never reach torch.
TORCH_FREE = ("runtime", "writers", "render", "metrics", "eval", "templates", "audio",
              "skeleton", "frontend", "files", "sessions", "config", "train.options")
# Modules that must never reach the runtime (they sit below it).
BELOW_RUNTIME = ("audio", "skeleton", "frontend", "files")
FORBIDDEN_EXTERNAL = "torch"


class Graph:
    """Modules of one source tree (`root` holds the top package) and their import edges."""

    def __init__(self, root, package: str = "gesturegen"):
        self.root, self.package = Path(root), package
        self.files = {}  # module name -> path
        for path in sorted((self.root / package).rglob("*.py")):
            parts = list(path.relative_to(self.root).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            self.files[".".join(parts)] = path
        self.edges = {m: set() for m in self.files}  # every import: own modules + external
        self.top_edges = {m: set() for m in self.files}  # module-level imports only
        for module, path in self.files.items():
            self._read(module, path)

    def _resolve(self, module: str, node) -> list[str]:
        """Absolute names an import statement brings in (submodules where they exist)."""
        if isinstance(node, ast.Import):
            return [a.name for a in node.names]
        base = node.module or ""
        if node.level:
            pkg = module.split(".")
            if not self.files[module].name == "__init__.py":
                pkg = pkg[:-1]
            pkg = pkg[:len(pkg) - node.level + 1]
            base = ".".join(pkg + ([base] if base else []))
        out = []
        for a in node.names:
            sub = f"{base}.{a.name}"
            out.append(sub if sub in self.files else base)
        return out

    def _read(self, module: str, path: Path) -> None:
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        top = {id(n) for n in tree.body if isinstance(n, (ast.Import, ast.ImportFrom))}
        for stmt in tree.body:  # imports under a module-level if/try also run at import
            if isinstance(stmt, (ast.If, ast.Try)):
                top |= {id(n) for n in ast.walk(stmt) if isinstance(n, (ast.Import,
                                                                        ast.ImportFrom))}
        for node in ast.walk(tree):
            if isinstance(node, (ast.Import, ast.ImportFrom)):
                for name in self._resolve(module, node):
                    self.edges[module].add(name)
                    if id(node) in top:
                        self.top_edges[module].add(name)

    def _targets(self, name: str, top_only: bool) -> set[str]:
        """What importing `name` runs: the module itself and its parent packages' tops."""
        out = set()
        parts = name.split(".")
        for k in range(1, len(parts)):  # parent packages: only their top level runs
            parent = ".".join(parts[:k])
            if parent in self.files:
                out.add(("top", parent))
        out.add(("top" if top_only else "all", name))
        return out

    def reach(self, start: str) -> set[str]:
        """Every module and external top-level name `start` can end up importing."""
        seen, todo, names = set(), list(self._targets(start, top_only=False)), set()
        while todo:
            kind, module = todo.pop()
            if (kind, module) in seen:
                continue
            seen.add((kind, module))
            names.add(module)
            if module not in self.files:
                continue
            for name in (self.edges if kind == "all" else self.top_edges)[module]:
                todo.extend(self._targets(name, top_only=False) if kind == "all" else
                            self._targets(name, top_only=True))
        return names

    def own(self, prefix: str) -> list[str]:
        full = f"{self.package}.{prefix}"
        return [m for m in self.files if m == full or m.startswith(full + ".")]

    def cycles(self) -> list[list[str]]:
        """Strongly connected groups of own modules (every import is an edge)."""
        graph = {m: {t for t in self.edges[m] if t in self.files and t != m}
                 for m in self.files}
        index, low, stack, on, groups = {}, {}, [], set(), []

        def visit(v):  # Tarjan, iterative enough for a package of this size
            index[v] = low[v] = len(index)
            stack.append(v)
            on.add(v)
            for w in sorted(graph[v]):
                if w not in index:
                    visit(w)
                    low[v] = min(low[v], low[w])
                elif w in on:
                    low[v] = min(low[v], index[w])
            if low[v] == index[v]:
                group = []
                while True:
                    w = stack.pop()
                    on.discard(w)
                    group.append(w)
                    if w == v:
                        break
                if len(group) > 1:
                    groups.append(sorted(group))

        for v in sorted(graph):
            if v not in index:
                visit(v)
        return groups


def violations(root, package: str = "gesturegen") -> list[str]:
    """One line per broken rule in the source tree under `root`; [] when the layering holds."""
    g = Graph(root, package)
    out = []
    for prefix in TORCH_FREE:
        for module in g.own(prefix):
            if any(n == FORBIDDEN_EXTERNAL or n.startswith(FORBIDDEN_EXTERNAL + ".")
                   for n in g.reach(module)):
                out.append(f"{module} reaches torch")
    runtime = f"{package}.runtime"
    for prefix in BELOW_RUNTIME:
        for module in g.own(prefix):
            if runtime in g.reach(module) - {module}:
                out.append(f"{module} reaches {runtime}")
    cli = f"{package}.cli"
    for module, targets in g.edges.items():
        if module == cli or module.startswith(cli + ".") or module == f"{package}.__main__":
            continue
        for t in targets:
            if t == cli or t.startswith(cli + "."):
                out.append(f"{module} imports {t}")
    out += [f"import cycle: {' -> '.join(group)}" for group in g.cycles()]
    return out
