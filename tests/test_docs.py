"""Readable from outside: every public function, class, method and property of the four
packages has a docstring (inherited ones count), and each package hands on its names."""

import importlib
import inspect
import pkgutil

import pytest

PACKAGES = ("frontend", "sim", "slam", "evaluation")


def public_objects():
    for package in PACKAGES:
        root = importlib.import_module(package)
        for info in pkgutil.iter_modules(root.__path__):
            module = importlib.import_module(f"{package}.{info.name}")
            for name, obj in vars(module).items():
                if name.startswith("_") or getattr(obj, "__module__", None) != module.__name__:
                    continue
                if inspect.isfunction(obj) or inspect.isclass(obj):
                    yield f"{module.__name__}.{name}", obj
                if inspect.isclass(obj):
                    for member, value in vars(obj).items():
                        if not member.startswith("_") and (inspect.isfunction(value) or isinstance(value, property)):
                            yield f"{module.__name__}.{name}.{member}", value.fget if isinstance(value, property) else value


def test_every_public_name_has_a_docstring():
    missing = [name for name, obj in public_objects() if not (inspect.getdoc(obj) or "").strip()]
    assert missing == []


@pytest.mark.parametrize("package", PACKAGES)
def test_each_package_hands_on_its_names(package):
    root = importlib.import_module(package)
    assert root.__all__ and all(hasattr(root, name) for name in root.__all__)
