"""The type stubs (marus/__init__.pyi) describe the module as it is: the same public names, the same
class members, the same parameter names and kinds."""

import ast
import inspect
import pathlib

import marus

STUB = pathlib.Path(marus.__file__).with_name("__init__.pyi")


def stub_tree() -> ast.Module:
    return ast.parse(STUB.read_text())


def public(name: str) -> bool:
    return not name.startswith("_") or name == "__version__"


def stub_parameters(node: ast.FunctionDef) -> list[tuple[str, str]]:
    args = node.args
    out = [(a.arg, "POSITIONAL_OR_KEYWORD") for a in args.posonlyargs + args.args]
    out += [(a.arg, "KEYWORD_ONLY") for a in args.kwonlyargs]
    return [(name, kind) for name, kind in out if name != "self"]


def runtime_parameters(function) -> list[tuple[str, str]]:
    signature = inspect.signature(function)
    return [
        (p.name, "KEYWORD_ONLY" if p.kind is p.KEYWORD_ONLY else "POSITIONAL_OR_KEYWORD")
        for p in signature.parameters.values()
        if p.name != "self"
    ]


def test_stub_and_module_have_the_same_public_names():
    names = set()
    for node in stub_tree().body:
        if isinstance(node, (ast.FunctionDef, ast.ClassDef)):
            names.add(node.name)
        elif isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
            names.add(node.target.id)
        elif isinstance(node, ast.Assign):
            names.update(t.id for t in node.targets if isinstance(t, ast.Name))
    assert {n for n in names if public(n)} == set(marus.__all__)
    assert {n for n in dir(marus) if public(n) and not inspect.ismodule(getattr(marus, n))} == set(marus.__all__)


def test_stub_functions_match_the_signatures():
    for node in stub_tree().body:
        if isinstance(node, ast.FunctionDef):
            assert stub_parameters(node) == runtime_parameters(getattr(marus, node.name)), node.name


def test_stub_classes_match_the_members():
    for node in stub_tree().body:
        if not isinstance(node, ast.ClassDef) or not public(node.name):
            continue
        cls = getattr(marus, node.name)
        if issubclass(cls, Exception):
            continue
        stub_members = {n.name for n in node.body if isinstance(n, ast.FunctionDef) and public(n.name)}
        runtime_members = {n for n in dir(cls) if public(n)}
        assert stub_members == runtime_members, node.name
        for member in node.body:
            if isinstance(member, ast.FunctionDef) and member.name not in ("__init__", "__len__"):
                runtime = getattr(cls, member.name)
                is_property = any(isinstance(d, ast.Name) and d.id == "property" for d in member.decorator_list)
                if is_property:
                    assert inspect.isdatadescriptor(runtime), f"{node.name}.{member.name} is not a property"
                else:
                    assert stub_parameters(member) == runtime_parameters(runtime), f"{node.name}.{member.name}"
            elif isinstance(member, ast.FunctionDef) and member.name == "__init__":
                assert stub_parameters(member) == runtime_parameters(cls), f"{node.name}()"


def test_everything_public_has_a_docstring():
    for name in marus.__all__:
        obj = getattr(marus, name)
        if name == "__version__":
            continue
        assert (obj.__doc__ or "").strip(), f"{name} has no docstring"
        if inspect.isclass(obj) and not issubclass(obj, Exception):
            for member in dir(obj):
                if public(member):
                    assert (getattr(obj, member).__doc__ or "").strip(), f"{name}.{member} has no docstring"
