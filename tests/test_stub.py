"""The hand-written stub python/tlfm_rs/_core.pyi matches the compiled module, both ways."""

from __future__ import annotations

import ast
import inspect
from pathlib import Path

import pytest
from tlfm_rs import _core

STUB = Path(__file__).resolve().parents[1] / "python" / "tlfm_rs" / "_core.pyi"


def _stub_tree() -> ast.Module:
    return ast.parse(STUB.read_text(encoding="utf-8"))


def _public(name: str) -> bool:
    return not name.startswith("_")


def _stub_top_level() -> dict[str, ast.AST]:
    out: dict[str, ast.AST] = {}
    for node in _stub_tree().body:
        if isinstance(node, (ast.ClassDef, ast.FunctionDef)):
            out[node.name] = node
        elif isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
            out[node.target.id] = node
    return out


def _stub_members(cls: ast.ClassDef) -> dict[str, ast.FunctionDef]:
    return {n.name: n for n in cls.body if isinstance(n, ast.FunctionDef)}


def _runtime_classes() -> list[str]:
    return sorted(n for n in dir(_core) if _public(n) and inspect.isclass(getattr(_core, n)))


def test_module_names_match():
    runtime = {n for n in dir(_core) if _public(n)}
    stub = {n for n in _stub_top_level() if _public(n)}
    assert runtime == stub
    assert "__version__" in _stub_top_level()
    for name in [
        "NarmaxStructure",
        "NarmaxSystem",
        "Rls",
        "batch_least_squares",
        "Nampc",
        "NampcSolution",
        "NampcController",
    ]:
        assert name in runtime


@pytest.mark.parametrize("name", _runtime_classes())
def test_class_members_match(name):
    cls = getattr(_core, name)
    stub_cls = _stub_top_level()[name]
    assert isinstance(stub_cls, ast.ClassDef)
    runtime = {n for n in dir(cls) if _public(n)}
    stub = {n for n in _stub_members(stub_cls) if _public(n)}
    assert runtime == stub, (
        f"{name}: only at runtime {runtime - stub}, only in stub {stub - runtime}"
    )


def _stub_params(fn: ast.FunctionDef) -> tuple[list[str], list[str]]:
    positional = [a.arg for a in fn.args.posonlyargs + fn.args.args]
    if positional and positional[0] in ("self", "cls"):
        positional = positional[1:]
    return positional, [a.arg for a in fn.args.kwonlyargs]


def _runtime_params(obj) -> tuple[list[str], list[str]] | None:
    try:
        sig = inspect.signature(obj)
    except (TypeError, ValueError):
        return None
    pos, kw = [], []
    for p in sig.parameters.values():
        if p.name in ("self", "cls", "$self", "$cls"):
            continue
        if p.kind is inspect.Parameter.KEYWORD_ONLY:
            kw.append(p.name)
        elif p.kind in (inspect.Parameter.POSITIONAL_ONLY, inspect.Parameter.POSITIONAL_OR_KEYWORD):
            pos.append(p.name)
    return pos, kw


def _callables():
    top = _stub_top_level()
    yield "batch_least_squares", _core.batch_least_squares, top["batch_least_squares"]
    for name in _runtime_classes():
        cls = getattr(_core, name)
        members = _stub_members(top[name])
        if "__init__" in members:
            yield f"{name}()", cls, members["__init__"]
        for m, node in members.items():
            if not _public(m):
                continue
            attr = inspect.getattr_static(cls, m)
            is_property = isinstance(attr, property) or inspect.isgetsetdescriptor(attr)
            if not is_property:
                yield f"{name}.{m}", getattr(cls, m), node


_CALLABLES = list(_callables())


@pytest.mark.parametrize("label,obj,node", _CALLABLES, ids=[c[0] for c in _CALLABLES])
def test_signatures_match(label, obj, node):
    runtime = _runtime_params(obj)
    if runtime is None:
        pytest.skip(f"{label}: no runtime signature")
    assert runtime == _stub_params(node), label


def test_properties_are_properties_in_the_stub():
    top = _stub_top_level()
    for name in _runtime_classes():
        cls = getattr(_core, name)
        for m, node in _stub_members(top[name]).items():
            if not _public(m):
                continue
            runtime_prop = inspect.isgetsetdescriptor(inspect.getattr_static(cls, m))
            decorators = {ast.unparse(d) for d in node.decorator_list}
            stub_prop = "property" in decorators or any(d.endswith(".setter") for d in decorators)
            assert runtime_prop == stub_prop, f"{name}.{m}"
