"""CORL's algorithms/offline/cql.py as a module, for the anchor harnesses.

CORL's module imports d4rl, gym, pyrallis and wandb at the top; none is used by its trainer,
so empty stand-ins are installed before the import (the harness runs without them installed).
"""
import importlib
import sys
import types


def import_corl_cql(corl_checkout):
    for name in ("d4rl", "gym", "pyrallis", "wandb"):
        sys.modules.setdefault(name, types.ModuleType(name))
    sys.modules["gym"].Env = object
    sys.modules["pyrallis"].wrap = lambda *a, **k: (lambda f: f)
    sys.path.insert(0, corl_checkout + "/algorithms/offline")
    return importlib.import_module("cql")
