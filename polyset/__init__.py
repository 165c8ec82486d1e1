"""polyset: polytopes in H- and V-representation that control engineers can trust.

>>> from polyset import Polytope
>>> P = Polytope.from_box([-1, -1], [1, 1])
>>> P.contains([0.5, 0.5])
True
"""

from . import lp
from .errors import (
    EmptySetError,
    InvalidInputError,
    NumericalError,
    PolysetError,
    SolverError,
    UnboundedSetError,
    UncertifiedLPError,
)
from .measure import VolumeResult, monte_carlo_volume, volume
from .operations import (
    affine_map,
    cartesian_product,
    convex_hull,
    intersection,
    inverse_affine_map,
    minkowski_sum,
    pontryagin_difference,
    sum_with_segment,
    translate,
)
from .polytope import Polytope
from .projection import project, shadow
from .sampling import sample
from .tolerance import DEFAULT, Tolerance
from .zonotope import Zonotope

__version__ = "0.1.0"

__all__ = [
    "DEFAULT", "EmptySetError", "InvalidInputError", "NumericalError", "Polytope",
    "PolysetError", "SolverError", "Tolerance", "UnboundedSetError", "UncertifiedLPError",
    "VolumeResult", "Zonotope", "affine_map",
    "cartesian_product", "convex_hull", "intersection", "inverse_affine_map", "lp",
    "minkowski_sum", "monte_carlo_volume", "pontryagin_difference", "project", "sample",
    "shadow", "sum_with_segment", "translate", "volume",
]
