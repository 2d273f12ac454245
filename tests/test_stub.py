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
        "NampcKernel",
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


# ---------------------------------------------------------------- docstrings and defaults


def _public_members():
    yield "_core", _core
    for name in sorted(n for n in dir(_core) if _public(n)):
        obj = getattr(_core, name)
        if name == "__version__":
            continue
        yield name, obj
        if inspect.isclass(obj):
            for m in sorted(n for n in vars(obj) if _public(n)):
                yield f"{name}.{m}", inspect.getattr_static(obj, m)


@pytest.mark.parametrize("label,obj", list(_public_members()), ids=lambda x: str(x))
def test_every_public_name_has_a_docstring(label, obj):
    if isinstance(obj, (staticmethod, classmethod)):
        obj = obj.__func__
    doc = inspect.getdoc(obj)
    assert doc and len(doc.strip()) >= 10, f"{label} has no docstring"
    if inspect.isclass(obj) and label != "NampcSolution":
        # a constructor with parameters documents them, numpy style
        assert "Parameters\n----------" in doc, label


def _stub_defaults(fn: ast.FunctionDef) -> dict[str, object]:
    args = fn.args
    positional = args.posonlyargs + args.args
    out: dict[str, object] = {}
    for a, d in zip(positional[len(positional) - len(args.defaults) :], args.defaults):
        out[a.arg] = ast.literal_eval(d)
    for a, d in zip(args.kwonlyargs, args.kw_defaults):
        if d is not None:
            out[a.arg] = ast.literal_eval(d)
    return out


def _runtime_defaults(obj) -> dict[str, object]:
    sig = inspect.signature(obj)
    return {
        p.name: p.default
        for p in sig.parameters.values()
        if p.default is not inspect.Parameter.empty
    }


@pytest.mark.parametrize("label,obj,node", _CALLABLES, ids=[c[0] for c in _CALLABLES])
def test_signature_defaults_match_the_stub(label, obj, node):
    # every compiled callable has a real signature (text_signature), with the stub's defaults
    runtime = _runtime_params(obj)
    assert runtime is not None, f"{label}: no runtime signature"
    assert runtime == _stub_params(node), label
    assert _runtime_defaults(obj) == _stub_defaults(node), label


def test_help_shows_the_real_defaults():
    text = inspect.getdoc(_core.Rls) or ""
    assert str(inspect.signature(_core.Rls)) == (
        "(n_params, *, forgetting=0.998, p0=100.0, trace_max=None, theta0=None)"
    )
    assert "forgetting : float, default 0.998" in text
    ctrl = inspect.getdoc(_core.NampcKernel) or ""
    for needle in ["horizon : int, default 30", "model steps", "q : float", "1/rad^2", "r_du"]:
        assert needle in ctrl, needle
