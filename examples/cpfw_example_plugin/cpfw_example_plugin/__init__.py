"""cpfw_example_plugin: a cpfw plugin package (a model, a scheme and a constraint).

Each module is declared in the ``cpfw`` entry-point group of pyproject.toml, so after
``pip install`` cpfw finds ``example_ou``, ``example_heun`` and ``example_box`` by name.
"""

__version__ = "0.1.0"
