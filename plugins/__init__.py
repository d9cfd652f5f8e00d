"""The built-in plugins of cpfw, installed as ``cpfw_plugins``.

Each module is listed in the ``cpfw`` entry-point group of pyproject.toml and registers itself
through the same pluggy hooks that a third-party package uses.
"""
