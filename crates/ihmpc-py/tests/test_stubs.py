"""The type stubs `_ihmpc.pyi` describe the compiled module: every function and constructor
with the parameters (names, kinds, defaults) of its runtime signature, every stubbed method and
property present."""

from __future__ import annotations

import ast
import inspect
from pathlib import Path

import pytest

import ihmpc
from ihmpc import _ihmpc

STUBS = ast.parse((Path(ihmpc.__file__).parent / "_ihmpc.pyi").read_text())
KINDS = {
    "posonlyargs": inspect.Parameter.POSITIONAL_ONLY,
    "args": inspect.Parameter.POSITIONAL_OR_KEYWORD,
    "kwonlyargs": inspect.Parameter.KEYWORD_ONLY,
}


def stub_parameters(f: ast.FunctionDef, skip_self: bool) -> list[tuple[str, object, object]]:
    """`(name, kind, default)` of the stub's parameters (`inspect.Parameter.empty`: none)."""
    a = f.args
    out = []
    positional = a.posonlyargs + a.args
    defaults = [inspect.Parameter.empty] * (len(positional) - len(a.defaults)) + [ast.literal_eval(d) for d in a.defaults]
    for arg, default in zip(positional, defaults):
        kind = KINDS["posonlyargs"] if arg in a.posonlyargs else KINDS["args"]
        out.append((arg.arg, kind, default))
    for arg, default in zip(a.kwonlyargs, a.kw_defaults):
        out.append((arg.arg, KINDS["kwonlyargs"], inspect.Parameter.empty if default is None else ast.literal_eval(default)))
    if a.vararg:
        out.append((a.vararg.arg, inspect.Parameter.VAR_POSITIONAL, inspect.Parameter.empty))
    if a.kwarg:
        out.append((a.kwarg.arg, inspect.Parameter.VAR_KEYWORD, inspect.Parameter.empty))
    if skip_self:
        out = out[1:]
    return out


def runtime_parameters(obj) -> list[tuple[str, object, object]]:
    sig = inspect.signature(obj)
    # A positional-or-keyword parameter is what a stub without `/` declares.
    return [
        (p.name, inspect.Parameter.POSITIONAL_OR_KEYWORD if p.kind == p.POSITIONAL_ONLY else p.kind, p.default)
        for p in sig.parameters.values()
        if p.name != "self"
    ]


FUNCTIONS = [n for n in STUBS.body if isinstance(n, ast.FunctionDef)]
CLASSES = [n for n in STUBS.body if isinstance(n, ast.ClassDef)]


@pytest.mark.parametrize("stub", FUNCTIONS, ids=lambda f: f.name)
def test_every_stubbed_function_has_the_runtime_signature(stub):
    assert stub_parameters(stub, skip_self=False) == runtime_parameters(getattr(_ihmpc, stub.name))


@pytest.mark.parametrize("stub", CLASSES, ids=lambda c: c.name)
def test_every_stubbed_class_has_its_constructor_methods_and_properties(stub):
    cls = getattr(_ihmpc, stub.name)
    for f in (n for n in stub.body if isinstance(n, ast.FunctionDef)):
        if f.name == "__init__":
            assert stub_parameters(f, skip_self=True) == runtime_parameters(cls), stub.name
            continue
        assert hasattr(cls, f.name), f"{stub.name}.{f.name}"
        decorators = {d.id for d in f.decorator_list if isinstance(d, ast.Name)}
        if not decorators & {"property", "staticmethod"} and not f.name.startswith("__"):
            assert stub_parameters(f, skip_self=True) == runtime_parameters(getattr(cls, f.name)), f"{stub.name}.{f.name}"


def test_everything_exported_is_stubbed():
    stubbed = {n.name for n in FUNCTIONS + CLASSES} | {
        t.id for n in STUBS.body if isinstance(n, ast.AnnAssign) for t in [n.target] if isinstance(t, ast.Name)
    }
    exported = set(ihmpc.__all__) - {"HOPPER_ENV_ID"}
    assert exported <= stubbed, exported - stubbed
