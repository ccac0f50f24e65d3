"""Modules that are also API functions: ``js.physics(...)``, ``js.render(...)``, ``js.train(...)``.

``jaxstruct.physics``, ``jaxstruct.render`` and ``jaxstruct.train`` are modules, and importing
one (or any module inside a package) sets it as the attribute of the same name on ``jaxstruct``,
so a function of that name there would be replaced. Instead the module itself is made callable,
forwarding to ``jaxstruct.api.<name>``.
"""

import sys
import types


class CallableModule(types.ModuleType):
    """A module whose call is ``jaxstruct.api.<its last name component>``."""

    def __call__(self, *args, **kwargs):
        from jaxstruct import api

        return getattr(api, self.__name__.rpartition(".")[2])(*args, **kwargs)


def make_callable(module_name: str) -> None:
    sys.modules[module_name].__class__ = CallableModule
