"""The library's one plotting helper: figures without pyplot, so no matplotlib backend is ever chosen or
switched in library code (a user's interactive backend stays as it is) and no figure needs closing."""

from __future__ import annotations

__all__ = ["subplots", "imsave", "Rectangle"]

_FIGURE_KEYS = ("figsize", "dpi", "constrained_layout", "layout", "facecolor")


def subplots(*args, **kwargs):
    """``(figure, axes)`` as ``pyplot.subplots(*args, **kwargs)`` makes them, on a bare
    ``matplotlib.figure.Figure`` (``figure.savefig`` renders it with Agg)."""
    from matplotlib.figure import Figure

    fig = Figure(**{k: kwargs.pop(k) for k in _FIGURE_KEYS if k in kwargs})
    return fig, fig.subplots(*args, **kwargs)


def imsave(path, img, **kwargs) -> None:
    """One array as an image file at native resolution (``matplotlib.image.imsave``)."""
    from matplotlib.image import imsave as save

    save(path, img, **kwargs)


def Rectangle(*args, **kwargs):
    """``matplotlib.patches.Rectangle``."""
    from matplotlib.patches import Rectangle as R

    return R(*args, **kwargs)
