"""The package docstring (vmpc_ros/__init__.py) names every sub-package and top-level module, so
that a reader of it sees the whole layout."""

from __future__ import annotations

import pkgutil

import vmpc_ros


def test_the_package_docstring_names_every_sub_package_and_module():
    names = [m.name for m in pkgutil.iter_modules(vmpc_ros.__path__)]
    assert len(names) >= 15  # 13 sub-packages and 2 modules: an empty listing cannot pass
    missing = [n for n in names if f"`{n}`" not in vmpc_ros.__doc__]
    assert missing == []
