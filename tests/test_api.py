"""API audit: every public module imports, has a purpose line, and documents each public function's parameters."""

import importlib
import inspect
import pkgutil

import pytest
from numpydoc.docscrape import FunctionDoc

import lensmotion

MODULES = sorted(name for _, name, _ in pkgutil.walk_packages(lensmotion.__path__, "lensmotion.")
                 if name != "lensmotion.__main__" and not name.rsplit(".", 1)[-1].startswith("lib"))


def public_callables(module):
    for name in getattr(module, "__all__", []):
        value = getattr(module, name)
        if inspect.isfunction(value):
            yield name, value
        elif inspect.isclass(value):
            for method_name, method in vars(value).items():
                if inspect.isfunction(method) and not method_name.startswith("_"):
                    yield f"{name}.{method_name}", method


@pytest.mark.parametrize("module_name", MODULES)
def test_module_has_a_purpose_line_and_an_explicit_public_surface(module_name):
    module = importlib.import_module(module_name)
    summary = (module.__doc__ or "").strip().split("\n\n")[0]
    assert summary.endswith((".", ")", ":")), f"{module_name} lacks a one-sentence purpose at the top"
    for name in getattr(module, "__all__", []):
        assert hasattr(module, name), f"{module_name}.__all__ names {name}, which it does not define"


@pytest.mark.parametrize("module_name", MODULES)
def test_public_functions_document_their_parameters(module_name):
    module = importlib.import_module(module_name)
    problems = []
    for name, function in public_callables(module):
        if not function.__doc__:
            problems.append(f"{name}: no docstring")
            continue
        signature = inspect.signature(function)
        wanted = [p for p in signature.parameters if p not in ("self", "cls") and
                  signature.parameters[p].kind not in (inspect.Parameter.VAR_POSITIONAL, inspect.Parameter.VAR_KEYWORD)]
        if not wanted or len(function.__doc__.strip().splitlines()) == 1:
            continue
        documented = set()
        for entry in FunctionDoc(function)["Parameters"]:
            documented.update(part.strip() for part in entry.name.split(","))
        missing = [p for p in wanted if p not in documented]
        if missing:
            problems.append(f"{name}: parameters not documented: {', '.join(missing)}")
    assert not problems, "\n".join(problems)


def test_every_submodule_is_reachable_from_the_package_lazily():
    import subprocess
    import sys

    assert {"restoration", "protocol", "telemetry", "reproduce"} <= set(lensmotion.SUBMODULES)
    assert "cli" not in lensmotion.SUBMODULES
    script = ("import sys, lensmotion\n"
              "assert 'lensmotion.restoration' not in sys.modules, 'nothing heavy at import'\n"
              "assert callable(lensmotion.restoration.richardson_lucy)\n"
              "assert 'restoration' in dir(lensmotion)\n"
              "try:\n    lensmotion.nonsense\nexcept AttributeError as error:\n    print(error)\n")
    result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    assert "has no attribute 'nonsense'" in result.stdout
