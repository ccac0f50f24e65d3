"""The relaxed Measure of Infeasibility as a dual root find (semismooth Newton, optimistix).

Split as optimistix splits its root finding:

* ``problem``: the relaxed primal and its dual (``DualProblem``, built from a ``ForceSystem`` by
  ``dual_problem``), the dual's value, gradient and block-assembled Hessian, and ``Relaxation``;
* ``newton``: ``SemismoothNewton``, the smoothing then semismooth Newton root finder;
* ``line_search``: its exact line search on phi;
* ``adjoint``: the implicit-function-theorem pullback of the root;
* ``root_find``: ``solve_dual`` and ``solve_dual_batch``, which run the solver through
  ``optimistix.root_find`` and attach the adjoint, and the status names.

Everything public is importable from ``jaxstruct.physics.solver`` itself.
"""

from jaxstruct.physics.solver.adjoint import implicit_pullback
from jaxstruct.physics.solver.line_search import exact_line_search
from jaxstruct.physics.solver.newton import SemismoothNewton, newton_direction
from jaxstruct.physics.solver.problem import (N_GENERATORS, DualProblem, Relaxation, contact_wrenches, dual_gradient,
                                              dual_hessian, dual_objective, dual_problem, generator_slack,
                                              primal_from_dual, pyramid_generators, smoothed_relu, solve_hessian)
from jaxstruct.physics.solver.root_find import (BatchSchedule, DualSolution, solve_dual, solve_dual_batch,
                                                status_index, status_message)

__all__ = [
    "N_GENERATORS", "BatchSchedule", "DualProblem", "DualSolution", "Relaxation", "SemismoothNewton",
    "contact_wrenches", "dual_gradient", "dual_hessian", "dual_objective", "dual_problem", "exact_line_search",
    "generator_slack", "implicit_pullback", "newton_direction", "primal_from_dual", "pyramid_generators",
    "smoothed_relu", "solve_dual", "solve_dual_batch", "solve_hessian", "status_index", "status_message",
]
