"""The relaxed Measure of Infeasibility as a dual root find (semismooth Newton, optimistix).

Split as optimistix splits its root finding:

* ``problem``: the relaxed primal and its dual (``DualProblem``, built from a ``ForceSystem`` by
  ``dual_problem``), the dual's value, gradient and block-assembled Hessian, and ``Relaxation``;
* ``newton``: ``SemismoothNewton``, the smoothing then semismooth Newton root finder;
* ``line_search``: its exact line search on phi;
* ``interior_point``: ``interior_point_start``, a primal-dual interior-point start for the
  batched Newton solve (its active set, then the exact dual root on it);
* ``adjoint``: the implicit-function-theorem pullback of the root;
* ``root_find``: ``solve_dual`` and ``solve_dual_batch``, which run the solver through
  ``optimistix.root_find`` and attach the adjoint, and the status names;
* ``polish``: ``polish_dual``, proximal rounds from the relaxed root to the exact optimum.

Everything public is importable from ``jaxstruct.physics.solver`` itself.
"""

from jaxstruct.physics.solver.adjoint import implicit_pullback
from jaxstruct.physics.solver.interior_point import InteriorPointStart, interior_point_start
from jaxstruct.physics.solver.line_search import exact_line_search
from jaxstruct.physics.solver.newton import SemismoothNewton, newton_direction
from jaxstruct.physics.solver.polish import ExactSolution, polish_dual, proximal_subproblem
from jaxstruct.physics.solver.problem import (N_GENERATORS, DualProblem, Relaxation, contact_wrenches, dual_gradient,
                                              dual_hessian, dual_objective, dual_problem, generator_rates,
                                              generator_slack, primal_from_dual, pyramid_generators, smoothed_relu,
                                              solve_hessian, weighted_hessian)
from jaxstruct.physics.solver.root_find import (START_MODES, STATUS_NAMES, BatchSchedule, DualSolution, newton_root_find,
                                                solve_dual, solve_dual_batch, status_index, status_message)

__all__ = [
    "N_GENERATORS", "START_MODES", "STATUS_NAMES", "BatchSchedule", "DualProblem", "DualSolution", "ExactSolution",
    "InteriorPointStart", "Relaxation",
    "SemismoothNewton", "contact_wrenches", "dual_gradient", "dual_hessian", "dual_objective", "dual_problem",
    "exact_line_search", "generator_rates", "generator_slack", "implicit_pullback", "interior_point_start",
    "newton_direction",
    "newton_root_find", "polish_dual", "primal_from_dual", "proximal_subproblem", "pyramid_generators",
    "smoothed_relu", "solve_dual", "solve_dual_batch", "solve_hessian", "status_index", "status_message",
    "weighted_hessian",
]
