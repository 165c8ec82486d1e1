"""Drawing polytopes on a caller's matplotlib Axes (2-D polygons, 3-D hull surfaces)."""

from __future__ import annotations

import numpy as np

from .errors import InvalidInputError, UnboundedSetError


def _ordered_polygon(V: np.ndarray) -> np.ndarray:
    c = V.mean(axis=0)
    ang = np.arctan2(V[:, 1] - c[1], V[:, 0] - c[0])
    return V[np.argsort(ang)]


def plot(P, ax=None, dims=(0, 1), *, facecolor="tab:blue", edgecolor="k", alpha=0.35,
         label=None, **kwargs):
    """Draw ``P`` projected onto ``dims`` (2 or 3 coordinates); returns the artist.

    With ``ax=None`` a new figure is made (3-D axes for three coordinates).
    """
    import matplotlib.pyplot as plt

    dims = list(dims)
    if len(dims) not in (2, 3):
        raise InvalidInputError(f"plot needs 2 or 3 coordinates, got {dims}")
    Q = P if list(range(P.dim)) == dims else P.project(dims)
    if Q.is_empty:
        raise InvalidInputError("nothing to draw: the set is empty")
    if not Q.is_bounded:
        raise UnboundedSetError("plot needs a bounded set (intersect it with a box first)")
    V = Q.vertices
    if ax is None:
        fig = plt.figure()
        ax = fig.add_subplot(111, projection="3d" if len(dims) == 3 else None)
    if len(dims) == 2:
        from matplotlib.patches import Polygon

        poly = _ordered_polygon(V) if len(V) > 2 else V
        patch = Polygon(poly, closed=True, facecolor=facecolor, edgecolor=edgecolor,
                        alpha=alpha, label=label, **kwargs)
        ax.add_patch(patch)
        ax.update_datalim(V)
        ax.autoscale_view()
        return patch
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection
    from scipy.spatial import ConvexHull

    hull = ConvexHull(V)
    faces = [V[s] for s in hull.simplices]
    coll = Poly3DCollection(faces, facecolor=facecolor, edgecolor="none", alpha=alpha,
                            label=label, **kwargs)
    ax.add_collection3d(coll)
    lo, hi = V.min(axis=0), V.max(axis=0)
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_zlim(lo[2], hi[2])
    return coll
