"""Every public function and method documents each of its parameters (numpydoc), as python-control checks.

The check walks every module of the package, takes each public function,
class constructor and public method defined there, and requires that its
docstring's ``Parameters`` section names each parameter of the signature
(``self``/``cls`` and ``*args``/``**kwargs`` excepted; ``x, P : ndarray``
names both). Type hints are required on the parameters of public functions.
"""

from __future__ import annotations

import importlib
import inspect
import pkgutil
import re

import pytest

import cvgnav

SKIP_MODULES = {"cvgnav.batch"}  # a deprecated re-export shim, documented where the names live
NUMBA_DISPATCHER = "CPUDispatcher"


def _modules():
    for info in pkgutil.iter_modules(cvgnav.__path__, "cvgnav."):
        if info.name not in SKIP_MODULES:
            yield importlib.import_module(info.name)


def _documented_parameters(doc: str) -> set[str]:
    """Names listed in the numpydoc Parameters (and Other Parameters) sections."""
    names: set[str] = set()
    lines = inspect.cleandoc(doc).splitlines()
    in_section = False
    for i, line in enumerate(lines):
        underline = i + 1 < len(lines) and re.fullmatch(r"-{3,}", lines[i + 1].strip() or "x")
        if underline:
            in_section = line.strip() in ("Parameters", "Other Parameters", "Attributes")
            continue
        if re.fullmatch(r"-{3,}", line.strip()):
            continue
        if in_section and line and not line.startswith(" "):
            head = line.split(" : ")[0].strip()
            for name in head.split(","):
                names.add(name.strip().lstrip("*"))
    return names


def _callables():
    for module in _modules():
        for name, obj in vars(module).items():
            if name.startswith("_") or getattr(obj, "__module__", None) != module.__name__:
                continue
            if type(obj).__name__ == NUMBA_DISPATCHER:
                obj = obj.py_func
            if inspect.isfunction(obj):
                yield f"{module.__name__}.{name}", obj, obj
            elif inspect.isclass(obj):
                if "__init__" in vars(obj) and not getattr(obj, "__dataclass_fields__", None):
                    yield f"{module.__name__}.{name}", obj.__init__, obj
                for attr, member in vars(obj).items():
                    if attr.startswith("_"):
                        continue
                    if isinstance(member, (classmethod, staticmethod)):
                        member = member.__func__
                    if inspect.isfunction(member):
                        yield f"{module.__name__}.{name}.{attr}", member, member


def _parameters(func) -> list[inspect.Parameter]:
    return [
        p
        for p in inspect.signature(func).parameters.values()
        if p.name not in ("self", "cls") and p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD)
    ]


CASES = sorted(_callables(), key=lambda c: c[0])


@pytest.mark.parametrize("name, func, doc_owner", CASES, ids=[c[0] for c in CASES])
def test_parameters_documented(name, func, doc_owner):
    params = _parameters(func)
    if not params:
        return
    doc = inspect.getdoc(doc_owner) or ""
    missing = [p.name for p in params if p.name not in _documented_parameters(doc)]
    assert not missing, f"{name}: parameters not in its docstring's Parameters section: {missing}"


@pytest.mark.parametrize(
    "name, func", [(n, f) for n, f, _ in CASES if "." not in n.removeprefix("cvgnav.").split(".", 1)[1]]
)
def test_public_functions_have_type_hints(name, func):
    missing = [p.name for p in _parameters(func) if p.annotation is inspect.Parameter.empty]
    assert not missing, f"{name}: parameters without a type hint: {missing}"


def test_the_checker_sees_a_missing_parameter():
    def documented(a: int, b: int) -> int:
        """Add.

        Parameters
        ----------
        a : int
            One.
        """
        return a + b

    assert _documented_parameters(documented.__doc__) == {"a"}
    assert [p.name for p in _parameters(documented)] == ["a", "b"]
