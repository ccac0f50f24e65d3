"""Training: the input pipeline, the train step, the loop, checkpoints and configs.

Calling the package is the API's ``js.train(config_or_path, out, **overrides)``
(``jaxstruct.api.train``; see ``jaxstruct._callable_module`` for why).
"""

from jaxstruct._callable_module import make_callable

make_callable(__name__)
