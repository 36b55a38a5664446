"""The identification package's layout: its modules import each other without cycles, and the
removed second model type stays removed."""
import ast
from pathlib import Path

import piezohybrid.ident as ident

PKG = Path(ident.__file__).resolve().parent


def module_imports(path: Path) -> set[str]:
    """ident modules imported at module level by ``path`` (absolute or relative imports)."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    out = set()
    for node in tree.body:
        if isinstance(node, ast.ImportFrom):
            mod = node.module or ""
            if node.level == 1:
                mod = "piezohybrid.ident." + mod if mod else "piezohybrid.ident"
            if mod.startswith("piezohybrid.ident."):
                out.add(mod.split(".")[2])
            elif mod == "piezohybrid.ident":
                out |= {a.name for a in node.names}
        elif isinstance(node, ast.Import):
            for a in node.names:
                if a.name.startswith("piezohybrid.ident."):
                    out.add(a.name.split(".")[2])
    return out


def graph() -> dict:
    return {p.stem: module_imports(p) for p in PKG.glob("*.py") if p.stem != "__init__"}


def find_cycle(g: dict):
    state = {}

    def visit(n, path):
        state[n] = 1
        for m in sorted(g.get(n, ())):
            if state.get(m) == 1:
                return path + [n, m]
            if m not in state:
                c = visit(m, path + [n])
                if c:
                    return c
        state[n] = 2
        return None

    for n in sorted(g):
        if n not in state:
            c = visit(n, [])
            if c:
                return c
    return None


def test_no_import_cycle_between_ident_modules():
    g = graph()
    assert {"kernel", "narx", "arx", "semilinear", "sugeno", "anfis", "refine", "domain", "poles"} <= set(g)
    assert find_cycle(g) is None, find_cycle(g)


def test_the_cycle_finder_finds_a_cycle():
    assert find_cycle({"anfis": {"sugeno"}, "sugeno": {"narx"}, "narx": {"anfis"}}) == ["anfis", "sugeno", "narx",
                                                                                     "anfis"]
    assert find_cycle({"a": {"b"}, "b": set()}) is None


def test_the_maps_do_not_know_the_model():
    """Each map module (fit, evaluation, gradient) stands below the NARX model and its step."""
    g = graph()
    for m in ("arx", "semilinear", "sugeno", "anfis"):
        assert not g[m] & {"narx", "kernel", "hybrid", "refine", "domain"}, (m, g[m])


def test_one_model_type():
    import piezohybrid.ident.anfis as anfis
    import piezohybrid.ident.narx as narx
    import piezohybrid.ident.sugeno as sugeno
    for mod, name in ((sugeno, "SugenoNarx"), (sugeno, "sugeno_narx_step"), (anfis, "fit_sugeno_narx"),
                      (narx, "as_narx_model"), (narx, "narx_step_box")):
        assert not hasattr(mod, name), name
