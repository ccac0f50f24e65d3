"""Physics in JAX: the force model, the relaxed MOI and its solver, the Hover Penalty, batching.

Calling the package is the API's ``js.physics(shapes_or_boxes, grad=False, config=None)``
(``jaxstruct.api.physics``; see ``jaxstruct._callable_module`` for why).
"""

from jaxstruct._callable_module import make_callable

make_callable(__name__)
