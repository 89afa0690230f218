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


def _keyword_functions():
    """Every public function, method or constructor that takes ``**kwargs`` (Python refuses unknown keywords for
    the others by itself)."""
    found = set()
    for module_name in MODULES:
        module = importlib.import_module(module_name)
        callables = list(public_callables(module))
        callables += [(f"{name}.__init__", vars(value)["__init__"]) for name in getattr(module, "__all__", [])
                      if inspect.isclass(value := getattr(module, name)) and "__init__" in vars(value)]
        for name, function in callables:
            if any(p.kind is p.VAR_KEYWORD for p in inspect.signature(function).parameters.values()):
                found.add(f"{module_name}.{name}")
    return found


#: Functions whose ``**kwargs`` are data, not options: any key is meaningful.
KEYWORDS_ARE_DATA = {"lensmotion.reproduce.common.derived_seed": "task parameters hashed into a seed"}


def _refusal_calls():
    """One call per function of :func:`_keyword_functions`, each with the keyword ``bogus_option``."""
    import numpy as np

    from pathlib import Path

    from lensmotion import batch, calibrate, camera, capture, designers, protocol, scenes
    from lensmotion.link import Link

    image = np.random.default_rng(0).random((32, 64))
    program = designers.parabolic(0.3, 250, 8)
    calls = {
        "lensmotion.calibrate.calibrate": lambda: calibrate.calibrate(image, image, bogus_option=1),
        "lensmotion.capture.capture_program": lambda: capture.capture_program(
            scenes.bar_scene((32, 64)), designers.hold(0.3), rng=1, bogus_option=1),
        "lensmotion.scenes.builtin_scene": lambda: scenes.builtin_scene("bar", bogus_option=1),
        "lensmotion.protocol.Message.__init__": lambda: protocol.Message("heartbeat", bogus_option=1),
        "lensmotion.protocol.encode_frame": lambda: protocol.encode_frame("heartbeat", 0, bogus_option=1),
        "lensmotion.link.Link.request": lambda: Link(object()).request("heartbeat", bogus_option=1),
        "lensmotion.link.Link.submit": lambda: Link(object()).submit("heartbeat", bogus_option=1),
        "lensmotion.camera.open_camera": lambda: camera.open_camera("aravis", bogus_option=1),
        "lensmotion.reproduce.common.reproduction_optics": lambda: __import__(
            "lensmotion.reproduce.common", fromlist=["reproduction_optics"]).reproduction_optics(bogus_option=1),
        "lensmotion.batch.Manifest.set": lambda: batch.Manifest(Path("/nonexistent/manifest.json"), "deblur").set(
            batch.BatchItem(Path("in.tif"), Path("out.tif")), "done", bogus_option=1),
    }
    try:
        from lensmotion import firmware, hil
        from lensmotion.device import Device
        from lensmotion.ports import InlinePort

        firmware.load_library()
    except Exception:  # noqa: BLE001 - the native ones are checked where the library exists
        return calls
    calls.update({
        "lensmotion.hil.HilSession.send": lambda: hil.HilSession().send("heartbeat", bogus_option=1),
        "lensmotion.hil.repeatability": lambda: hil.repeatability(program, [1, 2], bogus_option=1),
        "lensmotion.ports.InlinePort.__init__": lambda: InlinePort(bogus_option=1),
        "lensmotion.device.Device.command": lambda: Device(InlinePort(rng=1)).command("heartbeat", bogus_option=1),
        "lensmotion.device.Device.configure_axis": lambda: Device(InlinePort(rng=1)).configure_axis(0, bogus_option=1),
        "lensmotion.device.Device.run_program": lambda: Device(InlinePort(rng=1)).run_program(program,
                                                                                             bogus_option=1),
    })
    return calls


def test_every_public_function_refuses_unknown_keywords():
    calls = _refusal_calls()
    unaudited = sorted(_keyword_functions() - set(calls) - set(KEYWORDS_ARE_DATA))
    # These are checked where the firmware library loads.
    native = {"lensmotion.hil.HilSession.send", "lensmotion.hil.repeatability", "lensmotion.ports.InlinePort.__init__",
              "lensmotion.device.Device.command", "lensmotion.device.Device.configure_axis",
              "lensmotion.device.Device.run_program"}
    assert [name for name in unaudited if name not in native] == [], \
        "a new public function takes **kwargs: add a call to _refusal_calls"
    for name, call in calls.items():
        with pytest.raises((TypeError, ValueError)) as caught:
            call()
        assert "bogus_option" in str(caught.value), f"{name}: {caught.value}"
